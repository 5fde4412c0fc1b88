"""``plantbake bench accuracy INPUT -o REPORT_DIR [--quick]``: what accuracy costs in time.

Sweeps one knob at a time with the others at the baseline (quality 'default', per-vertex):
samples per point, SH bands, billboard error epsilon, texel density, per-vertex against
per-texel transfer, interreflection bounces, one- against two-sided transfer, and the quality
presets of ``pipeline.plan.QUALITY_PRESETS`` as whole combinations. For every setting:

* seconds and peak RSS of each stage it needs (transfer, cluster, bake, export; load and
  cleanup run once per plant), asset size on disk (the exported folder);
* transfer error: relative RMS of the per-vertex SH transfer against a converged reference
  (``--reference-samples`` rays, 6 bands, 3 bounces, two-sided, another seed), bands beyond the
  setting's counted as error (Parseval: the L2 error of the transfer function on the sphere);
  and the same at random points on the leaves, where the bake uses the transfer (per-vertex:
  interpolated from the vertices; per-texel: computed at the points);
* image error: FLIP mean and PSNR over the plant's pixels, billboard LoD of the setting against
  the original mesh lit with the *reference* transfer (so the figure holds every error of the
  setting, not only the billboarding), three lightings x four orbit views, the renderer's
  cameras, lighting and metrics (``renderer.compare``).

Work is reused: a transfer is computed once per distinct (samples, bands, bounces, sides), a
cloud once per epsilon; the reference (transfer, surface points, images) is cached in
``REPORT_DIR/reference/`` per plant and settings. The translucent-card experiment measures the
SH-band finding of NOTES.md: a two-sided leaf with transmittance ~ reflectance relit by a light
moving from its front to its back, at 2..5 bands against 8 bands and the exact response.

Writes ``REPORT_DIR/report.md``, ``report.json`` and PNG plots (plots.py).
Timings are wall seconds on a shared machine: the load average is recorded with each setting.
"""
from bench.accuracy.card import translucent_card
from bench.accuracy.cli import cmd
from bench.accuracy.measure import relative_rms
from bench.accuracy.pareto import pareto_front
from bench.accuracy.runner import run_bench
from bench.accuracy.settings import Setting, sweep

__all__ = ["Setting", "cmd", "pareto_front", "relative_rms", "run_bench", "sweep", "translucent_card"]
