"""Draw docs/images/architecture.png: the stages, the artifacts between them, and the packages
around the pipeline. Run from the repository root: ``python docs/figures/architecture.py``."""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "images" / "architecture.png"

STAGES = [("load", "pipeline/load"), ("cleanup", "pipeline/cleanup"), ("plan", "pipeline/plan"),
          ("transfer", "pipeline/transfer\n+ kernels/*.cl"), ("cluster", "pipeline/cluster"),
          ("bake", "pipeline/bake"), ("export", "pipeline/export")]
ARTIFACTS = ["Plant", "Plant", "EffectPlan", "Transfer", "BillboardCloud", "BakedTextures", "USD asset"]


def box(ax, x, y, w, h, text, face, size=9, bold=False):
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08",
                                fc=face, ec="#333333", lw=1.0))
    ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=size,
            weight="bold" if bold else "normal")


def arrow(ax, x0, y0, x1, y1, text=None):
    ax.add_patch(FancyArrowPatch((x0, y0), (x1, y1), arrowstyle="-|>", mutation_scale=12,
                                 color="#333333", lw=1.0))
    if text:
        ax.text((x0 + x1) / 2, (y0 + y1) / 2 + 0.12, text, ha="center", va="bottom", fontsize=7,
                style="italic", color="#225")


def main() -> None:
    fig, ax = plt.subplots(figsize=(13, 6.2))
    ax.set_xlim(0, 14.6)
    ax.set_ylim(0, 6.4)
    ax.axis("off")
    w, h, gap = 1.55, 0.9, 0.5
    y = 3.6
    ax.text(0.2, 5.95, "pipeline/  (stages: one entry point (artifact, settings) -> artifact each)",
            fontsize=10, weight="bold")
    box(ax, 0.1, 2.9, 14.4, 2.85, "", "#f4f6fb")
    for i, ((name, pkg), art) in enumerate(zip(STAGES, ARTIFACTS)):
        x = 0.3 + i * (w + gap)
        box(ax, x, y, w, h, f"{name}\n{pkg}", "#dfe8f7", size=7.5, bold=False)
        if i + 1 < len(STAGES):
            arrow(ax, x + w, y + h / 2, x + w + gap, y + h / 2, art)
        else:
            ax.text(x + w / 2, y - 0.15, art, ha="center", va="top", fontsize=7, style="italic")
    box(ax, 0.3, 3.05, 6.0, 0.4, "model.py: artifacts, frames, units, shapes  |  errors.py  |  limits.py",
        "#ffffff", size=7.5)
    box(ax, 6.5, 3.05, 7.8, 0.4, "color.py (sRGB)  |  sh.py (SH)  |  daylight.py  |  publish.py  |  job.py (runs the stages)  |  cli/",
        "#ffffff", size=7.5)
    box(ax, 9.9, 4.75, 4.4, 0.75, "transfer/backends: one protocol\nOpenCL (PoCL) | Embree | numpy oracle",
        "#fff4d6", size=7.5)
    # consumers
    box(ax, 0.6, 0.5, 3.6, 1.5, "renderer/\nGLSL on headless EGL: shadow, sky,\nbillboards / original, tonemap\npathtrace/: Mitsuba 3 reference",
        "#e3f3e3", size=8)
    box(ax, 5.0, 0.5, 3.6, 1.5, "jobs/\nledger = queue (SQLite | Redis)\nworkers, atomic publish,\nstatus, report/", "#e3f3e3", size=8)
    box(ax, 9.4, 0.5, 3.6, 1.5, "bench/\ntransfer, cluster, bake, render,\nqueue, accuracy, ground truth",
        "#f3e3e3", size=8)
    for x in (2.4, 6.8, 11.2):
        arrow(ax, x, 2.0, x, 2.9)
    ax.text(7.3, 2.35, "depend on pipeline, never the reverse", ha="center", fontsize=8, color="#522")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110, bbox_inches="tight")


if __name__ == "__main__":
    main()
