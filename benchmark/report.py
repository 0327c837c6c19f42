"""Tables (Markdown, CSV, the paper's Table 1 layout) and the paper's Figure 4 from results."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from mcloc.files import PNG_SOFTWARE, atomic_open

from .belief import PoseBelief
from .episodes import EpisodeSpec
from .grids import YAW, X, Y
from .metrics import METRICS, PAPER_METRICS
from .results import Results, ResultsError, same_data


class MixedRunsError(ResultsError):
    """Runs that differ in protocol, dataset, seed, episode count or search mode were merged."""


def _fmt(v: dict[str, Any]) -> str:
    x, (lo, hi) = v["value"], v["ci95"]
    floored = f" ({v['floored']} at floor)" if v.get("floored") else ""
    return f"{x:.4g} [{lo:.4g}, {hi:.4g}]{floored}"


def _arrow(m: str) -> str:
    return "(higher is better)" if METRICS[m].higher_is_better else "(lower is better)"


def markdown_table(results: Results) -> str:
    """Rows: metrics (the paper's first); columns: context sizes; cells: value [95% CI]."""
    h = results.header
    ks = [str(k) for k in h.contexts]
    per = results.per_context
    names = [m for m in (*PAPER_METRICS, *[a for a in METRICS if a not in PAPER_METRICS]) if m in per[ks[0]]]
    absent = [c for c, ok in results.components.items() if not ok]
    search = f", search {h.search}" if h.search else ""
    lines = [f"# {h.model.name} ({h.model.kind}) on {h.dataset['fingerprint']}, protocol {h.protocol}{search}",
             "", "| metric | " + " | ".join(f"k={k}" for k in ks) + " |", "|---|" + "---|" * len(ks)]
    for m in names:
        lines.append(f"| {m} | " + " | ".join(_fmt(per[k][m]) for k in ks) + " |")
    lines.append("")
    lines.append("episodes per k: " + ", ".join(f"{k}: {per[k]['episodes']}" for k in ks))
    if "xy_truth_outside_grid" in per[ks[0]]:
        lines.append("targets outside the x, y grid (scored in its edge cell): "
                     + ", ".join(f"{k}: {per[k]['xy_truth_outside_grid']}" for k in ks))
    if absent:
        lines.append(f"not estimated by this model (not scored): {', '.join(absent)}")
    trained_on = h.model.checkpoint_trained_on
    if trained_on and trained_on != h.dataset.get("fingerprint"):
        lines.append(f"note: the checkpoint was trained on dataset {trained_on}, not on the scored dataset "
                     f"{h.dataset.get('fingerprint')}")
    lines.append("cells: value [95% bootstrap CI]; " + "; ".join(f"{m}: {METRICS[m].description} {_arrow(m)}"
                                                                  for m in names if m in PAPER_METRICS))
    return "\n".join(lines) + "\n"


def write_csv(path: Path, results: Results) -> None:
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "k", "metric", "value", "ci95_low", "ci95_high", "episodes", "higher_is_better"])
        for k, agg in results.per_context.items():
            for m, v in agg.items():
                if isinstance(v, dict):
                    w.writerow([results.header.model.name, k, m, v["value"], v["ci95"][0], v["ci95"][1],
                                agg["episodes"], METRICS[m].higher_is_better])


def _differences(runs: list[Results]) -> list[list[str]]:
    """Per run, what of its comparable identity differs from the first run's (``key=value`` items, none where
    nothing does); the search mode is compared between generative runs only (a discriminative run has none)."""
    first = runs[0].header.comparable()
    search = next((r.header.search for r in runs if r.header.search), None)
    out = []
    for r in runs:
        c = r.header.comparable()
        d = [f"{k}={c[k]}" for k in c if k not in ("search", "dataset") and c[k] != first[k]]
        if not same_data(r.header.dataset, runs[0].header.dataset):
            d.append(f"dataset={r.header.dataset.get('content_fingerprint') or c['dataset']}")
        if c["search"] and c["search"] != search:
            d.append(f"search={c['search']}")
        out.append(d)
    return out


def merge_tables(paths: list[Path], metrics: tuple[str, ...] = PAPER_METRICS, allow_mixed: bool = False) -> str:
    """The paper's Table 1 layout from several results.json: one table per metric, rows models, columns k.

    Runs must share protocol, dataset fingerprint, seed, episodes per k and search mode; with
    ``allow_mixed`` they may differ, and each row then says how it differs from the first. A row whose plugin
    did not run in the sandbox (``mcloc-bench run --sandbox``) is marked ``†``."""
    runs = [Results.load(p) for p in paths]
    diffs = _differences(runs)
    if any(diffs) and not allow_mixed:
        bad = next(i for i, d in enumerate(diffs) if d)
        raise MixedRunsError(f"{paths[bad]} is not comparable with {paths[0]}: it has {', '.join(diffs[bad])} "
                             f"(the first has {runs[0].header.comparable()}); pass --allow-mixed to merge anyway")
    ks = sorted({k for r in runs for k in r.per_context}, key=int)
    out = []
    for m in metrics:
        out += [f"### {m}: {METRICS[m].description} {_arrow(m)}", "",
                "| model | " + " | ".join(f"k={k}" for k in ks) + " |", "|---|" + "---|" * len(ks)]
        for r, d in zip(runs, diffs, strict=True):
            cells = []
            for k in ks:
                v = r.per_context.get(k, {}).get(m)
                cells.append(_fmt(v) if v else "n/a")
            shown = ", ".join(x for x in d if not x.startswith("search="))  # the label shows the search
            label = r.header.model.name + (f" ({r.header.search})" if r.header.search else "") + (f" [{shown}]" if shown else "")
            label += "" if r.header.sandbox else " †"
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        out.append("")
    if any(not r.header.sandbox for r in runs):
        out += ["† not sandboxed: the plugin ran as trusted code (mcloc-bench run --sandbox runs it in a sandbox)", ""]
    return "\n".join(out)


def write_figures(folder: Path, name: str, specs: list[EpisodeSpec], target_images: np.ndarray, poses: np.ndarray,
                  beliefs: list[PoseBelief], records: list[dict[str, Any]]) -> list[Path]:
    """The paper's Figure 4 per episode, from the maps that were scored: target image, x,y map with context
    (cyan), truth (green) and estimate (magenta), and the yaw map. ``poses`` (B, k + 1, 5): context, target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, s in enumerate(specs):
        belief, ctx, truth = beliefs[i], poses[i, :-1], poses[i, -1]
        fig, axes = plt.subplots(1, 3, figsize=(11, 3.4), dpi=100, gridspec_kw={"width_ratios": [1, 1.25, 1.6]})
        axes[0].imshow(np.transpose(target_images[i], (1, 2, 0)), interpolation="nearest")
        axes[0].set_title("target")
        axes[0].axis("off")
        ax = axes[1]
        if belief.xy is not None:
            ax.imshow(np.exp(belief.xy[0]).T, origin="lower", extent=(X.lo, X.hi, Y.lo, Y.hi), cmap="viridis")
            est = records[i].get("xy_est")
            if est:
                ax.plot(*est, "x", color="magenta", ms=10, mew=2, label="estimate")
        ax.plot(ctx[:, 0], ctx[:, 1], "o", color="cyan", ms=4, mfc="none", label="context")
        ax.plot(truth[0], truth[1], "+", color="lime", ms=12, mew=2, label="truth")
        ax.set_xlim(X.lo, X.hi)
        ax.set_ylim(Y.lo, Y.hi)
        ax.set_title("p(x, y)")
        ax.legend(fontsize=6, loc="lower right")
        ax = axes[2]
        if belief.yaw is not None:
            ax.plot(YAW.centres, np.exp(belief.yaw[0]), color="k", lw=1)
            if "yaw_est" in records[i]:
                ax.axvline(records[i]["yaw_est"], color="magenta", lw=1.5, label="estimate")
        for c in ctx[:, 3]:
            ax.axvline(c, color="cyan", lw=0.6, alpha=0.7)
        ax.axvline(truth[3], color="lime", lw=1.5, label="truth")
        ax.set_xlim(-180, 180)
        ax.set_xlabel("yaw (degrees)")
        ax.set_title("p(yaw)")
        ax.legend(fontsize=6)
        fig.suptitle(f"{name}: test scene {s.scene}, k={s.k}, target frame {s.target}", fontsize=9)
        fig.tight_layout()
        p = folder / f"episode_k{s.k}_scene{s.scene}.png"
        fig.savefig(p, metadata={"Software": PNG_SOFTWARE})
        plt.close(fig)
        paths.append(p)
    return paths
