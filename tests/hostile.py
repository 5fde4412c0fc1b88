"""Builders of hostile inputs (issue 18) and the checks every refusal must pass: exit 2, one stderr
line naming the file and the problem, no traceback, nothing left behind. Used by
tests/load/test_hostile_inputs.py, tests/export/test_hostile_outputs.py and
tests/render/test_hostile_assets.py."""
from __future__ import annotations

import io
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.examples.glb import glb_bytes
from pipeline.model import Material

REPO = Path(__file__).resolve().parents[1]
CLI = [shutil.which("plantbake")] if shutil.which("plantbake") else [sys.executable, "-m", "pipeline.cli"]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def run_cli(args: list[str], cwd: Path, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=ENV, **kw)


def assert_one_line_error(r: subprocess.CompletedProcess, names: str, words: str = "",
                          code: int = 2) -> str:
    """Exit ``code``, exactly one stderr line, no traceback; the line contains ``names`` (the
    file) and ``words`` (the problem, case-insensitive). Returns the line."""
    err = r.stderr.strip()
    assert r.returncode == code, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert len(err.splitlines()) == 1, err
    assert names in err, (names, err)
    assert words.lower() in err.lower(), (words, err)
    return err


def tree(folder: Path) -> list[str]:
    """Every path under ``folder`` (hidden ones included), relative, sorted."""
    return sorted(p.relative_to(folder).as_posix() for p in Path(folder).rglob("*"))


def png_bytes(size=(8, 8), rgba=(40, 160, 40, 255)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGBA", size, rgba).save(buf, format="PNG")
    return buf.getvalue()


def png_header_claiming(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims ``width`` x ``height`` (a decompression bomb's header)."""
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + \
        chunk(b"IEND", b"")


def write_glb(path: Path, positions=None, image: bytes | None = None, image_uri: str | None = None,
              patch=None) -> Path:
    """A one-triangle GLB (``pipeline.examples.glb``; positions (3, 3)) with an optional textured
    leaf material whose image is replaced by raw ``image`` bytes (corrupt ones too) or by an
    ``image_uri``. ``patch(doc)`` edits the JSON last."""
    pos = np.asarray(positions if positions is not None else [[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    textured = image is not None or image_uri is not None
    mat = Material(name="leaf", base_color=np.ones(4, np.float32), alpha_mode="MASK",
                   texture=np.full((8, 8, 4), 200, np.uint8) if textured else None)
    data = glb_bytes(pos, np.array([[0, 1, 2]]), np.zeros(1, np.int64), [mat],
                     uvs=np.array([[[0, 0], [1, 0], [0, 1]]], np.float32))
    json_len = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + json_len])
    binary = data[20 + json_len + 8:]
    if image is not None:  # a new buffer view at the end of the binary chunk holds the bytes
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(image)})
        doc["images"][0]["bufferView"] = len(doc["bufferViews"]) - 1
        binary += image + b"\0" * (-len(image) % 4)
    elif image_uri is not None:
        doc["images"][0] = {"uri": image_uri}
    doc["buffers"][0]["byteLength"] = len(binary)
    if patch:
        patch(doc)
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 28 + len(js) + len(binary))
                     + struct.pack("<I4s", len(js), b"JSON") + js
                     + struct.pack("<I4s", len(binary), b"BIN\x00") + binary)
    return path


USD_TRIANGLE = '''    point3f[] points = [(0,0,0), (1,0,0), (0,1,0)]
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
'''


def write_usda(path: Path, body: str = USD_TRIANGLE, header: str = "", prim_meta: str = "") -> Path:
    """A USDA file with one Mesh prim "/p" (the default prim) holding ``body``."""
    meta = f'(\n    defaultPrim = "p"\n{header})\n'
    path.write_text(f"#usda 1.0\n{meta}def Mesh \"p\" {prim_meta}\n{{\n{body}}}\n")
    return path


def in_small_filesystem(size: str, script: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    """Run the shell ``script`` with a fresh tmpfs of ``size`` (e.g. "256k") mounted at $FS, in a
    private mount namespace (``unshare``; as root, or as a user through a user namespace): a
    real filesystem that really fills up, gone when the script ends."""
    fs = cwd / "fs"
    fs.mkdir(exist_ok=True)
    user = [] if os.geteuid() == 0 else ["--user", "--map-root-user"]
    inner = f'mount -t tmpfs -o size={size} tmpfs "$FS" && {script}'
    return subprocess.run(["unshare", *user, "--mount", "sh", "-c", inner], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, env={**ENV, "FS": str(fs)})
