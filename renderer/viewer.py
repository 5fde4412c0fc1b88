"""A minimal interactive viewer: frames rendered headless (EGL) and shown in a Tk window.

No windowing GL library is needed (moderngl-window, GLFW and pyglet are not dependencies): the
same offscreen renderer draws each frame and Tk displays it. Keys: arrows orbit, +/- zoom,
[ and ] time of day -/+ 30 min, w cycles weather, l toggles the level of detail, s the sun
mode, q or Escape quits.
"""
from __future__ import annotations

import numpy as np


def run_viewer(scene_path, kw: dict) -> None:
    import tkinter as tk

    from renderer.camera import orbit_camera
    from renderer.cli import _lighting_opts, _settings
    from renderer.lights import resolve_lighting
    from renderer.render import Renderer
    from renderer.scene import load_scene
    from pipeline.daylight import parse_time

    sc = load_scene(scene_path)
    st = _settings(kw)
    r = Renderer()
    state = {"az": 30.0, "el": 20.0, "dist": 1.05, "time": parse_time(kw["time_"] or "12:00"),
             "weather": kw["weather"] or "clear", "lod": "billboards", "sun_mode": st.sun_mode}
    root = tk.Tk()
    root.title(f"plantbake view {scene_path}")
    label = tk.Label(root)
    label.pack()
    status = tk.Label(root, anchor="w")
    status.pack(fill="x")

    def draw():
        m = int(round(state["time"] * 60)) % (24 * 60)
        t = f"{m // 60:02d}:{m % 60:02d}"
        kw2 = {**kw, "weather": state["weather"]}
        lt = resolve_lighting(sc.lights, _lighting_opts(kw2, time=t))
        cam = orbit_camera(sc.plant_bounds(), state["az"], state["el"], state["dist"],
                           kw["fov"] or 40.0, st.width / st.height, sc.bounds())
        st.lod, st.sun_mode = state["lod"], state["sun_mode"]
        res = r.render(sc, lt, cam, st)
        img = res.image[..., :3]
        ppm = b"P6 %d %d 255\n" % (img.shape[1], img.shape[0]) + np.ascontiguousarray(img).tobytes()
        photo = tk.PhotoImage(data=ppm, format="PPM")
        label.configure(image=photo)
        label.image = photo
        status.configure(text=f"{t} {state['weather']} {state['lod']} sun:{state['sun_mode']} "
                              f"{res.stats['seconds']['frame'] * 1000:.0f} ms, {res.stats['triangles']} triangles")

    def key(e):
        k = e.keysym
        if k in ("q", "Escape"):
            root.destroy()
            return
        if k == "Left":
            state["az"] -= 10
        elif k == "Right":
            state["az"] += 10
        elif k == "Up":
            state["el"] = min(89.0, state["el"] + 5)
        elif k == "Down":
            state["el"] = max(-10.0, state["el"] - 5)
        elif k in ("plus", "equal"):
            state["dist"] /= 1.15
        elif k == "minus":
            state["dist"] *= 1.15
        elif k == "bracketleft":
            state["time"] -= 0.5
        elif k == "bracketright":
            state["time"] += 0.5
        elif k == "w":
            ws = ["clear", "hazy", "overcast"]
            state["weather"] = ws[(ws.index(state["weather"]) + 1) % 3]
        elif k == "l":
            state["lod"] = "original" if state["lod"] == "billboards" else "billboards"
        elif k == "s":
            state["sun_mode"] = "paper" if state["sun_mode"] == "transfer" else "transfer"
        else:
            return
        draw()

    root.bind("<Key>", key)
    draw()
    root.mainloop()
