"""An interactive viewer: frames rendered headless (EGL) and shown in a Tk window.

No windowing GL library is needed (moderngl-window, GLFW and pyglet are not dependencies): the
same offscreen renderer draws each frame and Tk displays it. What a redraw costs: the geometry
and textures are uploaded once (the Renderer keeps them), the sky is projected into SH once per
lighting change (time of day or weather: cached per key), the per-instance light buffers once
per lighting, so a redraw after an orbit is the passes (shadow, sky, main, tonemap) plus reading
back the 8-bit image and handing it to Tk (the linear image is not read).

The status line shows the frame time (the whole redraw, wall clock) and the passes' time beside
it. ``--log`` also prints that line for every frame on stdout (for scripts and tests).
Keys: arrows orbit, +/- zoom, [ and ] time of day -/+ 30 min, w cycles weather, l cycles the
level of detail (billboards, original, auto), s the sun mode, q or Escape quits.
"""
from __future__ import annotations

import sys
import time
import tkinter as tk

import numpy as np

from pipeline.daylight import parse_time
from renderer.camera import orbit_camera
from renderer.lights import resolve_lighting
from renderer.options import lighting_opts, render_settings
from renderer.render import LODS, SUN_MODES, Renderer
from renderer.scene import load_scene

WEATHERS = ("clear", "hazy", "overcast")


class Viewer:
    """State and redraw of one window; ``key(name)`` applies a key as Tk would."""

    def __init__(self, scene_path, kw: dict, log: bool = False):
        self.kw, self.log = kw, log
        self.scene = load_scene(scene_path)
        self.st = render_settings(kw, read_linear=False)
        self.renderer = Renderer()
        self.state = {"az": 30.0, "el": 20.0, "dist": 1.05, "time": parse_time(kw["time_"] or "12:00"),
                      "weather": kw["weather"] or "clear", "lod": "billboards", "sun_mode": self.st.sun_mode}
        self._lights: dict[tuple, object] = {}
        self.frames = 0
        self.root = tk.Tk()
        self.root.title(f"plantbake view {scene_path}")
        self.label = tk.Label(self.root)
        self.label.pack()
        self.status = tk.Label(self.root, anchor="w")
        self.status.pack(fill="x")
        self.root.bind("<Key>", lambda e: self.key(e.keysym))

    def _time_text(self) -> str:
        m = int(round(self.state["time"] * 60)) % (24 * 60)
        return f"{m // 60:02d}:{m % 60:02d}"

    def lighting(self):
        """The lighting of the current time and weather (projected once per combination)."""
        key = (self._time_text(), self.state["weather"])
        if key not in self._lights:
            kw2 = {**self.kw, "weather": self.state["weather"]}
            self._lights[key] = resolve_lighting(self.scene.lights, lighting_opts(kw2, time=key[0]))
        return self._lights[key]

    def draw(self) -> str:
        t0 = time.perf_counter()
        s, st = self.state, self.st
        lt = self.lighting()
        cam = orbit_camera(self.scene.plant_bounds(), s["az"], s["el"], s["dist"],
                           self.kw["fov"] or 40.0, st.width / st.height, self.scene.bounds())
        st.lod, st.sun_mode = s["lod"], s["sun_mode"]
        res = self.renderer.render(self.scene, lt, cam, st)
        img = np.ascontiguousarray(res.image[..., :3])
        photo = tk.PhotoImage(data=b"P6 %d %d 255\n" % (img.shape[1], img.shape[0]) + img.tobytes(), format="PPM")
        self.label.configure(image=photo)
        self.label.image = photo
        self.root.update_idletasks()
        frame = time.perf_counter() - t0
        sec = res.stats["seconds"]
        text = (f"{self._time_text()} {s['weather']} {s['lod']} sun:{s['sun_mode']} az {s['az']:g} el {s['el']:g} | "
                f"frame {frame * 1000:.0f} ms (passes {sec['passes'] * 1000:.0f} ms: shadow {sec['shadow'] * 1000:.0f}, "
                f"sky {sec['sky'] * 1000:.0f}, main {sec['main'] * 1000:.0f}, tonemap {sec['tonemap'] * 1000:.0f}) "
                f"{res.stats['triangles']} triangles")
        self.status.configure(text=text)
        self.frames += 1
        if self.log:
            print(f"frame {self.frames}: {text}", flush=True)
        return text

    def key(self, k: str) -> None:
        s = self.state
        if k in ("q", "Escape"):
            self.root.destroy()
            return
        moves = {"Left": ("az", -10), "Right": ("az", 10), "bracketleft": ("time", -0.5),
                 "bracketright": ("time", 0.5)}
        if k in moves:
            s[moves[k][0]] += moves[k][1]
        elif k == "Up":
            s["el"] = min(89.0, s["el"] + 5)
        elif k == "Down":
            s["el"] = max(-10.0, s["el"] - 5)
        elif k in ("plus", "equal"):
            s["dist"] /= 1.15
        elif k == "minus":
            s["dist"] *= 1.15
        elif k == "w":
            s["weather"] = WEATHERS[(WEATHERS.index(s["weather"]) + 1) % len(WEATHERS)]
        elif k == "l":
            s["lod"] = LODS[(LODS.index(s["lod"]) + 1) % len(LODS)]
        elif k == "s":
            s["sun_mode"] = SUN_MODES[(SUN_MODES.index(s["sun_mode"]) + 1) % len(SUN_MODES)]
        else:
            return
        self.draw()


def run_viewer(scene_path, kw: dict, log: bool = False) -> None:
    v = Viewer(scene_path, kw, log)
    v.root.after(0, v.draw)
    v.root.mainloop()
    if log:
        print(f"quit after {v.frames} frames", flush=True)
    sys.stdout.flush()
