"""Image error of a setting against the path-traced original plant (renderer/pathtrace): the
ground truth the self-reference (the original LoD lit with a converged transfer) cannot give.

Per (lighting, view) of ``Imaging``, two reference renders of the cleaned plant (seeds 1, 2,
``spp`` each, cached in ``REPORT_DIR/reference/pathtraced`` per plant, sky, view, size, spp and
seed); a setting's billboards (linear, premultiplied, background off) are measured against their
mean with ``renderer.pathtrace.metrics.image_metrics`` (FLIP over the pixels either covers,
coverage ratio, IoU, luminance ratio on fully covered pixels), and the seeds against each other
give the noise floor.
"""
from __future__ import annotations

import time

import numpy as np

from bench.accuracy.imaging import Imaging
from renderer.pathtrace.metrics import METRICS, image_metrics
from renderer.pathtrace.sky import sky_with_sun

SEEDS = (1, 2)
DEFAULT_SPP = 16


class PathtracedReference:
    def __init__(self, plant, imaging: Imaging, spp: int, cache_dir, log):
        # the path tracer (Mitsuba) is a heavy optional extra: imported only when it is used
        from renderer.pathtrace.compare import reference_pair

        t0 = time.perf_counter()
        self.spp = int(spp)
        self.refs: dict[tuple[str, int], tuple[np.ndarray, dict]] = {}
        rendered = 0.0
        for label, lt in imaging.lightings.items():
            sky = sky_with_sun(lt)
            for vi, cam in enumerate(imaging.cameras):
                pair, secs = reference_pair(plant, sky, cam, (imaging.size, imaging.size), self.spp,
                                            SEEDS, cache_dir)
                rendered += secs
                self.refs[(label, vi)] = (np.mean(pair, 0), image_metrics(pair[0], pair[1]))
        self.seconds = time.perf_counter() - t0
        log(f"path-traced reference: {len(self.refs)} views x {len(SEEDS)} seeds at {self.spp} spp, "
            f"{rendered:.0f} s rendering ({self.seconds:.0f} s in all, cached renders reused)")

    def errors(self, linear: dict) -> dict:
        """{'overall': {metric, metric_floor}, 'per_view': [...]} of premultiplied images."""
        per = []
        for key, (ref, floor) in self.refs.items():
            m = image_metrics(ref, linear[key])
            per.append({"lighting": key[0], "view": key[1], **m,
                        **{f"{k}_floor": floor[k] for k in METRICS}})
        overall = {}
        for k in METRICS:
            for name in (k, f"{k}_floor"):
                v = [p[name] for p in per if np.isfinite(p[name])]
                overall[name] = float(np.mean(v)) if v else float("nan")
        return {"overall": overall, "per_view": per}
