"""The sky background: the lighting's lat-long radiance map (uploaded once per lighting) and
the sun disk, drawn behind everything with a full-screen triangle at the far plane after the
geometry, depth-tested (<=), so only the samples nothing covers are shaded."""
from __future__ import annotations

import moderngl
import numpy as np

from renderer.packing import mat_bytes


def environment_texture(r, lighting):
    """The lat-long background of ``lighting`` as a float texture, cached on the renderer."""
    if r._env is not None and r._env_src is lighting.background:
        return r._env
    if r._env is not None:
        r._env.release()
    img = np.ascontiguousarray(np.flipud(lighting.background[:, :, :3]), np.float32)
    tex = r.ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), dtype="f4")
    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x, tex.repeat_y = True, False
    r._env, r._env_src = tex, lighting.background
    return tex


def sky_pass(r, lighting, camera, sun_disk: bool, background: bool) -> None:
    """Fill the samples of the bound target that are still at the far plane (depth 1, as
    cleared) with the sky seen through ``camera``."""
    r.ctx.enable(moderngl.DEPTH_TEST)
    r.ctx.depth_func = "<="
    environment_texture(r, lighting).use(4)
    ps = r.p_sky
    r.set_uniform(ps, "u_inv_viewproj", mat_bytes(np.linalg.inv(camera.viewproj)))
    r.set_uniform(ps, "u_env", 4)
    r.set_uniform(ps, "u_sun", bool(lighting.has_sun and sun_disk))
    r.set_uniform(ps, "u_sun_dir", tuple(float(v) for v in lighting.sun_direction))
    half = np.radians(lighting.sun_angle_deg / 2)
    omega = 2 * np.pi * (1 - np.cos(half))
    r.set_uniform(ps, "u_sun_radiance", tuple(float(v) for v in lighting.sun_irradiance / omega))
    r.set_uniform(ps, "u_sun_cos", float(np.cos(half)))
    r.set_uniform(ps, "u_scale", 1.0 if background else 0.0)
    r.vao_full.render(moderngl.TRIANGLES, vertices=3)
    r.ctx.depth_func = "<"
