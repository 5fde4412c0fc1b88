"""PNG plots of ``plantbake bench accuracy`` (matplotlib, Agg backend; none when it is missing).

``write_plots(report, folder) -> list[Path]``:

* ``accuracy_<knob>.png`` per knob: image error (FLIP over the plant) and transfer error (relative
  RMS) against the setting's total seconds, the knob's Pareto front (time vs FLIP) marked;
* ``accuracy_overview.png``: every distinct setting, coloured by knob, the Pareto front over all
  of them, and the quality presets as stars (the README's main plot);
* ``translucent_card.png``: relit front/back response of a translucent card to a light moving
  from its front to its back, at 2..5 bands against 8 bands and the exact response.
"""
from __future__ import annotations

from pathlib import Path

from bench.accuracy.pareto import image_error, image_error_name, pareto_front
from bench.accuracy.report import _fmt_value


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def plot_knob(plt, knob: str, rows: list[dict], path: Path) -> Path:
    t = [r["seconds_total"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    flip = [image_error(r) for r in rows]
    for ax, e, name, log in ((axes[0], flip, image_error_name(rows), False),
                             (axes[1], [r["transfer_rel_rms_points"] for r in rows],
                              "transfer error at leaf points (rel. RMS)", True)):
        ax.plot(t, e, "o", color="#4c72b0", ms=6, label="settings")
        front = pareto_front(list(zip(t, flip)))
        ax.plot([t[i] for i in front], [e[i] for i in front], "s--", color="#dd8452", mfc="none", ms=11,
                label="Pareto front (time vs FLIP)")
        for r, x, y in zip(rows, t, e):
            lab = _fmt_value(knob, r["value"]) + (" (base)" if r.get("baseline") else "")
            ax.annotate(lab, (x, y), textcoords="offset points", xytext=(5, 5), fontsize=8)
        ax.set_xscale("log")
        if log and min(e) > 0:
            ax.set_yscale("log")
        ax.set_xlabel("seconds (transfer + cluster + bake + export)")
        ax.set_ylabel(name)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"knob: {knob}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_overview(plt, report: dict, path: Path) -> Path:
    rows = report["sweep"]
    seen, pts, labels, knobs = set(), [], [], []
    for r in rows:
        if r["label"] in seen:
            continue
        seen.add(r["label"])
        pts.append((r["seconds_total"], image_error(r)))
        labels.append(r["label"])
        knobs.append(r["knob"])
    fig, ax = plt.subplots(figsize=(9, 5.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, k in enumerate(dict.fromkeys(knobs)):
        sel = [j for j in range(len(pts)) if knobs[j] == k and k != "presets"]
        if sel:
            ax.plot([pts[j][0] for j in sel], [pts[j][1] for j in sel], "o", color=colours[i % len(colours)],
                    label=f"{k} sweep", alpha=0.8)
    front = pareto_front(pts)
    ax.plot([pts[i][0] for i in front], [pts[i][1] for i in front], "k--", lw=1, label="Pareto front")
    for i in front:
        ax.annotate(labels[i], pts[i], textcoords="offset points", xytext=(4, -10), fontsize=6.5)
    for r in rows:
        if r["knob"] == "presets":
            ax.plot(r["seconds_total"], image_error(r), "*", ms=16, color="#c44e52", mec="k")
            ax.annotate(f"--quality {r['value']}", (r["seconds_total"], image_error(r)), textcoords="offset points",
                        xytext=(6, 6), fontsize=9, weight="bold")
    ax.set_xscale("log")
    ax.set_xlabel("seconds per bake (transfer + cluster + bake + export)")
    ax.set_ylabel(f"image error: {image_error_name(rows)} (lower is better)")
    ax.set_title(f"What accuracy costs: {report['plant']['name']} ({report['plant']['triangles']:,} triangles)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_card(plt, card: dict, path: Path) -> Path:
    c = card["curves"]
    th = c["theta_deg"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, side in zip(axes, ("front", "back")):
        ax.plot(th, c[f"exact_{side}_green"], "k-", lw=2.5, alpha=0.35, label="exact")
        for r in card["rows"]:
            b = r["bands"]
            style = ":" if b == card["reference_bands"] else "-"
            ax.plot(th, c[f"bands_{b}_{side}_green"], style, label=f"{b} bands ({b * b} coeff.)")
        ax.set_xlabel("light angle from the leaf normal (deg): 0 = front lit, 180 = back lit")
        ax.set_title(f"{side} side seen, green (t/r = {card['ratio_transmit_reflect'][1]:.2f})")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("relit response (transfer in the light direction)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Translucent leaf card: 2 bands do not follow the light, 3 bands do")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_plots(report: dict, folder: Path) -> list[Path]:
    """All plots of a report into ``folder``; [] when matplotlib is not installed."""
    plt = _plt()
    if plt is None:
        return []
    folder = Path(folder)
    out = [plot_overview(plt, report, folder / "accuracy_overview.png")]
    by_knob: dict[str, list[dict]] = {}
    for r in report["sweep"]:
        by_knob.setdefault(r["knob"], []).append(r)
    for knob, rows in by_knob.items():
        out.append(plot_knob(plt, knob, rows, folder / f"accuracy_{knob}.png"))
    out.append(plot_card(plt, report["translucent_card"], folder / "translucent_card.png"))
    return out
