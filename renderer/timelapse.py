"""Time-lapse: one frame per time of day, written as numbered PNGs and an animated GIF."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.daylight import parse_time
from pipeline.errors import SettingsError


def parse_times(spec: str, frames: int) -> list[str]:
    """'06:00..20:00' with N frames -> N evenly spaced 'HH:MM' (both ends included);
    'a,b,c' -> that list."""
    if ".." in spec:
        a, b = spec.split("..", 1)
        ta, tb = parse_time(a), parse_time(b)
        if frames < 2 or frames > 10000:
            raise SettingsError(f"--frames {frames} must be 2..10000 for a time range")
        if tb <= ta:
            raise SettingsError(f"time range {spec!r} must increase")
        hs = np.linspace(ta, tb, frames)
    else:
        hs = [parse_time(t) for t in spec.split(",") if t.strip()]
        if not hs:
            raise SettingsError(f"no times in {spec!r}")
    out = []
    for h in hs:
        m = int(round(h * 60))
        out.append(f"{m // 60:02d}:{m % 60:02d}")
    return out


def frame_paths(out: Path, n: int) -> list[Path]:
    return [out.with_name(f"{out.stem}_{i:04d}{out.suffix or '.png'}") for i in range(n)]


def write_timelapse(frames: list[np.ndarray], out: Path, labels: list[str] | None = None,
                    fps: float = 6.0) -> dict:
    """Write frames (H, W, 3|4 uint8) as OUT_0000.png... and OUT.gif; returns the paths."""
    from PIL import Image, ImageDraw

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    paths = frame_paths(out, len(frames))
    images = []
    for i, (f, p) in enumerate(zip(frames, paths)):
        im = Image.fromarray(f[..., :3])
        if labels:
            ImageDraw.Draw(im).text((6, 4), labels[i], fill=(255, 255, 255))
        im.save(p)
        images.append(im)
    gif = out.with_suffix(".gif")
    images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return {"frames": [str(p) for p in paths], "animation": str(gif)}
