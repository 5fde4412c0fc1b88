"""An OpenCL driver whose compiler does not know the machine's CPU (PyPI's PoCL 3.0 with LLVM 14
on an AMD Zen 5 calls it 'generic' and cannot build a kernel) is one clear line naming the way
out, through the real driver and the real CLI; where the driver compiles, the same commands work."""
from __future__ import annotations

import shutil
import subprocess
import sys

import trimesh

from pipeline.transfer.backends.opencl_runtime import UNKNOWN_CPU, driver_cannot_target

CLI = [shutil.which("plantbake")] if shutil.which("plantbake") else [sys.executable, "-m", "pipeline.cli"]

# PoCL's build log for that case, as PoCL 3.0-rc2 writes it
POCL_LOG = ("Build on <pyopencl.Device 'pthread-AMD EPYC' on 'Portable Computing Language'>:\n\n"
            "error: unknown target CPU 'generic'\nDevice pthread-AMD EPYC failed to build the program")


def first_device():
    import pyopencl as cl

    return [d for p in cl.get_platforms() for d in p.get_devices()][0]


def test_the_unknown_cpu_log_becomes_one_line_naming_the_driver_and_the_way_out():
    found = UNKNOWN_CPU.search(POCL_LOG)
    assert found and found.group(1) == "generic"
    assert UNKNOWN_CPU.search("error: use of undeclared identifier 'x'") is None  # a kernel bug stays one
    dev = first_device()
    line = driver_cannot_target(dev, found.group(1))
    assert "\n" not in line and dev.name.strip() in line and "'generic'" in line
    assert "--backend embree" in line and "PoCL >= 5.0" in line


def test_transfer_on_a_driver_that_cannot_compile_is_exit_2_and_one_line(tmp_path):
    """With the OpenCL backend: exit 0 and the npz where the driver compiles; where it cannot,
    exit 2, one ``plantbake: error:`` line naming the CPU and --backend embree, no traceback and
    no output file. The Embree backend works either way."""
    path = tmp_path / "box.obj"
    trimesh.creation.box().export(path)
    out = tmp_path / "t.npz"
    common = ["--samples", "16", "--bands", "2"]
    r = subprocess.run(CLI + ["transfer", str(path), "-o", str(out), "--backend", "opencl", *common],
                       capture_output=True, text=True, timeout=300)
    if r.returncode == 0:
        assert out.exists()
    else:
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and "Traceback" not in r.stderr and not out.exists()
        assert lines[-1].startswith("plantbake: error:") and "cannot compile for this CPU" in lines[-1]
        assert "--backend embree" in lines[-1]
    alt = tmp_path / "e.npz"
    r = subprocess.run(CLI + ["transfer", str(path), "-o", str(alt), "--backend", "embree", *common],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and alt.exists(), r.stderr


def test_the_launcher_takes_a_device_whose_driver_compiles_where_one_does():
    """Of several CPU drivers (PyPI's PoCL beside a newer one, in either order), the launcher
    takes one that builds a kernel; the probe names the others' reason in one line."""
    import pyopencl as cl

    from pipeline.transfer.backends import opencl_runtime

    devices = [d for p in cl.get_platforms() for d in p.get_devices()]
    errors = [opencl_runtime.compile_error(cl, d) for d in devices]
    assert all(e is None or ("\n" not in e and d.name.strip() in e) for d, e in zip(devices, errors))
    chosen = opencl_runtime.device()
    if any(e is None for e in errors):
        assert opencl_runtime.compile_error(cl, chosen) is None
    else:
        assert chosen.int_ptr == devices[0].int_ptr or chosen.name == devices[0].name
