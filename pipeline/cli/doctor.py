"""``plantbake doctor [--json]``: OpenCL devices, EGL renderer, package versions."""
from __future__ import annotations

import click

from pipeline import optional_extras

KEY_PACKAGES = ("numpy", "scipy", "pyopencl", "pocl-binary-distribution", "trimesh", "Pillow",
                "embreex", "OpenImageIO", "usd-core", "pymeshlab", "moderngl", "click",
                "redis", "rectpack", "flip-evaluator")


def opencl_devices() -> tuple[list[dict], str | None]:
    """([{platform, platform_version, name, type, version, compute_units, global_mem_mb,
    compile_error}], error); error also when no device's driver builds a kernel."""
    try:
        import pyopencl as cl
    except Exception as exc:  # noqa: BLE001 - report, never crash the doctor
        return [], f"pyopencl not importable: {exc}"
    # imported here: runs in the probe's child process, and the CLI's help stays fast
    from pipeline.transfer.backends.opencl_runtime import compile_error

    out = []
    try:
        platforms = cl.get_platforms()
    except Exception as exc:  # noqa: BLE001 - e.g. no ICD loader / no platform at all
        return [], f"no OpenCL platform: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}"
    for p in platforms:
        try:
            devices = p.get_devices()
        except Exception:  # noqa: BLE001 - a platform without devices
            devices = []
        for d in devices:
            out.append({
                "platform": p.name.strip(), "platform_version": p.version.strip(),
                "name": d.name.strip(), "type": cl.device_type.to_string(d.type),
                "version": d.version.strip(), "compute_units": int(d.max_compute_units),
                "global_mem_mb": int(d.global_mem_size // (1 << 20)),
                "compile_error": compile_error(cl, d),  # the launcher's own probe
            })
    if not out:
        return out, "no OpenCL device found"
    if all(d["compile_error"] for d in out):  # devices, but none whose compiler builds a kernel
        return out, out[0]["compile_error"]
    return out, None


def egl_renderer() -> tuple[dict | None, str | None]:
    try:
        import moderngl

        ctx = moderngl.create_standalone_context(backend="egl")
        try:
            info = {"renderer": ctx.info.get("GL_RENDERER"), "version": ctx.info.get("GL_VERSION"),
                    "vendor": ctx.info.get("GL_VENDOR")}
        finally:
            ctx.release()
        return info, None
    except Exception as exc:  # noqa: BLE001 - report, never crash the doctor
        msg = str(exc).strip().splitlines()
        return None, f"no headless EGL context: {msg[0] if msg else type(exc).__name__}"


def probe(func_name: str, timeout: float = 120.0):
    """Run ``opencl_devices`` or ``egl_renderer`` in a child process: a broken driver may crash
    the process (segfault) instead of raising, and the doctor must still report."""
    import json
    import subprocess
    import sys

    code = (f"import json; from pipeline.cli.doctor import {func_name} as f; "
            f"print('@@' + json.dumps(f()))")
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"{func_name} probe timed out after {timeout:.0f} s"
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("@@")), None)
    if r.returncode != 0 or line is None:
        how = f"signal {-r.returncode}" if r.returncode < 0 else f"exit {r.returncode}"
        return None, f"{func_name.replace('_', ' ')} probe crashed ({how})"
    value, error = json.loads(line[2:])
    return value, error


def package_versions() -> dict[str, str | None]:
    from importlib import metadata

    out = {}
    for name in KEY_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


@click.command(name="doctor")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def doctor(as_json):
    """Check the machine: OpenCL platforms and devices, the EGL renderer, key package versions.

    Exits 1 when no OpenCL device is found, or none whose driver builds a kernel (the transfer
    stage's OpenCL backend needs one)."""
    import json
    import platform
    import sys

    devices, cl_error = probe("opencl_devices")
    devices = devices or []
    egl, egl_error = probe("egl_renderer")
    report = {
        "python": sys.version.split()[0], "platform": platform.platform(),
        "opencl": {"devices": devices, "error": cl_error},
        "egl": {"info": egl, "error": egl_error},
        "packages": package_versions(),
        "reference": dict(zip(("available", "detail"), optional_extras.status())),
        "ok": cl_error is None,
    }
    if as_json:
        click.echo(json.dumps(report, indent=2))
    else:
        click.echo(f"python {report['python']} on {report['platform']}")
        click.echo("OpenCL:")
        for d in devices:
            click.echo(f"  {d['platform']} / {d['name']} ({d['type']}): {d['version']}, "
                       f"{d['compute_units']} compute units, {d['global_mem_mb']} MiB"
                       + ("; cannot build kernels" if d["compile_error"] else ""))
        if cl_error:
            click.echo(f"  {cl_error}")
        click.echo(f"EGL: {egl['renderer']} ({egl['version']})" if egl else f"EGL: {egl_error}")
        click.echo("packages: " + ", ".join(f"{k} {v or 'MISSING'}" for k, v in report["packages"].items()))
        ref = report["reference"]
        click.echo(f"path-traced reference (optional): {'yes' if ref['available'] else 'no'}, {ref['detail']}")
    if cl_error:
        hint = "" if devices else " (install pyopencl[pocl] for a CPU device)"
        click.echo(f"plantbake: error: {cl_error}{hint}", err=True)
        raise SystemExit(1)
