"""Tables (Markdown, CSV, the paper's Table 1 layout) and the paper's Figure 4 from results."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from walker.files import atomic_open

from .episodes import EpisodeBatch
from .grids import YAW, X, Y
from .metrics import AGGREGATES, PAPER_METRICS


def _fmt(v: dict[str, Any]) -> str:
    x, (lo, hi) = v["value"], v["ci95"]
    return f"{x:.4g} [{lo:.4g}, {hi:.4g}]"


def markdown_table(results: dict[str, Any]) -> str:
    """Rows: metrics (the paper's first); columns: context sizes; cells: value [95% CI]."""
    h = results["header"]
    ks = [str(k) for k in h["contexts"]]
    per = results["per_context"]
    names = [m for m in (*PAPER_METRICS, *[a for a in AGGREGATES if a not in PAPER_METRICS]) if m in per[ks[0]]]
    absent = [c for c, ok in results["components"].items() if not ok]
    lines = [f"# {h['model']['name']} ({h['model']['kind']}) on {h['dataset']['fingerprint']}, protocol {h['protocol']}",
             "", "| metric | " + " | ".join(f"k={k}" for k in ks) + " |", "|---|" + "---|" * len(ks)]
    for m in names:
        lines.append(f"| {m} | " + " | ".join(_fmt(per[k][m]) for k in ks) + " |")
    lines.append("")
    lines.append("episodes per k: " + ", ".join(f"{k}: {per[k]['episodes']}" for k in ks))
    if absent:
        lines.append(f"not estimated by this model (not scored): {', '.join(absent)}")
    lines.append("cells: value [95% bootstrap CI]; " + "; ".join(f"{m}: {AGGREGATES[m][2]}" for m in names if m in PAPER_METRICS))
    return "\n".join(lines) + "\n"


def write_csv(path: Path, results: dict[str, Any]) -> None:
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "k", "metric", "value", "ci95_low", "ci95_high", "episodes"])
        for k, agg in results["per_context"].items():
            for m, v in agg.items():
                if isinstance(v, dict):
                    w.writerow([results["header"]["model"]["name"], k, m, v["value"], v["ci95"][0], v["ci95"][1],
                                agg["episodes"]])


def merge_tables(paths: list[Path], metrics: tuple[str, ...] = PAPER_METRICS) -> str:
    """The paper's Table 1 layout from several results.json: one table per metric, rows models, columns k."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    ks = sorted({k for r in runs for k in r["per_context"]}, key=int)
    out = []
    for m in metrics:
        out += [f"### {m}: {AGGREGATES[m][2]}", "", "| model | " + " | ".join(f"k={k}" for k in ks) + " |",
                "|---|" + "---|" * len(ks)]
        for r in runs:
            cells = []
            for k in ks:
                v = r["per_context"].get(k, {}).get(m)
                cells.append(_fmt(v) if v else "n/a")
            out.append(f"| {r['header']['model']['name']} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def write_figures(folder: Path, name: str, batch: EpisodeBatch, truth: np.ndarray, belief: Any,
                  records: list[dict[str, Any]]) -> list[Path]:
    """The paper's Figure 4 per episode: target image, x,y map with context (cyan), truth (green) and
    estimate (magenta), and the yaw map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(batch.size):
        fig, axes = plt.subplots(1, 3, figsize=(11, 3.4), dpi=100, gridspec_kw={"width_ratios": [1, 1.25, 1.6]})
        axes[0].imshow(np.transpose(batch.target_images[i], (1, 2, 0)), interpolation="nearest")
        axes[0].set_title("target")
        axes[0].axis("off")
        ax = axes[1]
        ctx = batch.context_poses[i]
        if belief.xy is not None:
            ax.imshow(np.exp(belief.xy[i]).T, origin="lower", extent=(X.lo, X.hi, Y.lo, Y.hi), cmap="viridis")
            est = records[i].get("xy_est")
            if est:
                ax.plot(*est, "x", color="magenta", ms=10, mew=2, label="estimate")
        ax.plot(ctx[:, 0], ctx[:, 1], "o", color="cyan", ms=4, mfc="none", label="context")
        ax.plot(truth[i, 0], truth[i, 1], "+", color="lime", ms=12, mew=2, label="truth")
        ax.set_xlim(X.lo, X.hi)
        ax.set_ylim(Y.lo, Y.hi)
        ax.set_title("p(x, y)")
        ax.legend(fontsize=6, loc="lower right")
        ax = axes[2]
        if belief.yaw is not None:
            ax.plot(YAW.centres, np.exp(belief.yaw[i]), color="k", lw=1)
            if "yaw_est" in records[i]:
                ax.axvline(records[i]["yaw_est"], color="magenta", lw=1.5, label="estimate")
        for c in ctx[:, 3]:
            ax.axvline(c, color="cyan", lw=0.6, alpha=0.7)
        ax.axvline(truth[i, 3], color="lime", lw=1.5, label="truth")
        ax.set_xlim(-180, 180)
        ax.set_xlabel("yaw (degrees)")
        ax.set_title("p(yaw)")
        ax.legend(fontsize=6)
        s = batch.specs[i]
        fig.suptitle(f"{name}: test scene {s.scene}, k={s.k}, target frame {s.target}", fontsize=9)
        fig.tight_layout()
        p = folder / f"episode_k{s.k}_scene{s.scene}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths
