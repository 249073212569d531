"""A study folder's summary.csv (per run), summary.md (per variant, over its training seeds) and plots."""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sea_lab.stats import Interval, format_interval, nested_interval

SUMMARY_COLUMNS = ("study", "variant", "seed", "episodes", "final_reward", "mae_sine_0p1hz_n", "mae_chirp_n",
                   "final_kl", "final_entropy", "train_wall_s")
# summary.md's columns: summary.csv's column, its heading, digits
VARIANT_METRICS = (("final_reward", "final reward", 2), ("mae_sine_0p1hz_n", "MAE sine 0.1 Hz [N]", 1),
                   ("mae_chirp_n", "MAE chirp [N]", 1))
FINAL_WINDOW = 10  # "final reward": mean episode reward of the last this-many training episodes
SMOOTH = 10  # plots: trailing mean over this many episodes before the band over seeds
# Student t quantile 0.975 for 1..30 degrees of freedom (the 95 % band of a mean over few seeds).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)
_LABELS = {"episode_reward": "episode reward", "mae_n": "MAE [N]", "kl": "KL (analytic, mean per update)",
           "entropy": "policy entropy", "explained_variance": "explained variance", "lr": "learning rate"}


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _float(x: Any) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def series(run_dir: Path, metric: str) -> np.ndarray:
    """Per-episode values of a metric in a run folder (episodes.csv or updates.csv), NaN where missing."""
    if metric in ("episode_reward", "mae_n"):
        rows = read_rows(run_dir / "episodes.csv")
    else:
        rows = read_rows(run_dir / "updates.csv")
    if not rows:
        return np.zeros(0)
    n = max(int(r["episode"]) for r in rows) + 1
    out = np.full(n, np.nan)
    for r in rows:
        out[int(r["episode"])] = _float(r.get(metric))
    return out


def mean_band(curves: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, low, high) over curves (truncated to the shortest); band = t-interval of the mean, 95 %."""
    n = min(len(c) for c in curves)
    data = np.stack([c[:n] for c in curves])
    mean = np.nanmean(data, 0)
    k = data.shape[0]
    if k < 2:
        return mean, mean, mean
    half = _T975[min(k - 1, len(_T975)) - 1] * np.nanstd(data, 0, ddof=1) / math.sqrt(k)
    return mean, mean - half, mean + half


def smooth(x: np.ndarray, window: int = SMOOTH) -> np.ndarray:
    """Trailing mean over up to ``window`` episodes (NaN-aware)."""
    out = np.full_like(x, np.nan)
    for i in range(len(x)):
        chunk = x[max(0, i - window + 1): i + 1]
        if np.isfinite(chunk).any():
            out[i] = np.nanmean(chunk)
    return out


def write_summary(folder: Path, study: str, runs: Sequence[dict[str, Any]]) -> Path:
    """summary.csv: one row per run (``runs``: variant, seed, dir, eval dict); summary.md: one row per
    variant (``variant_intervals``). The path of summary.csv."""
    rows = [_run_row(study, r) for r in runs]
    path = folder / "summary.csv"
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SUMMARY_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)
    write_variant_summary(folder / "summary.md", study, rows)
    return path


def _run_row(study: str, r: dict[str, Any]) -> dict[str, Any]:
    """A run's summary.csv row, from its folder's episodes.csv and updates.csv and its evaluation."""
    run_dir = Path(r["dir"])
    reward = series(run_dir, "episode_reward")
    kl, ent = series(run_dir, "kl"), series(run_dir, "entropy")
    ev = r.get("eval") or {}
    tail = reward[-FINAL_WINDOW:] if len(reward) else np.array([np.nan])
    return {"study": study, "variant": r["variant"], "seed": r["seed"], "episodes": len(reward),
            "final_reward": float(np.nanmean(tail)) if np.isfinite(tail).any() else math.nan,
            "mae_sine_0p1hz_n": ev.get("mae_sine_0p1hz_n", math.nan),
            "mae_chirp_n": ev.get("mae_chirp_n", math.nan),
            "final_kl": float(np.nanmean(kl[-FINAL_WINDOW:])) if np.isfinite(kl).any() else math.nan,
            "final_entropy": float(np.nanmean(ent[-FINAL_WINDOW:])) if np.isfinite(ent).any() else math.nan,
            "train_wall_s": r.get("train_wall_s", math.nan)}


def variant_intervals(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per variant (in the order of its first run): ``variant``, ``seeds`` and, for each VARIANT_METRICS
    column, an ``Interval`` over the variant's training seeds (``stats.nested_interval``, rows grouped
    by seed: a seed's several values would be averaged first). ``rows``: summary.csv's, one per run."""
    out = []
    for variant in dict.fromkeys(r["variant"] for r in rows):
        sel = [r for r in rows if r["variant"] == variant]
        row: dict[str, Any] = {"variant": variant, "seeds": len({int(r["seed"]) for r in sel})}
        for key, _, _ in VARIANT_METRICS:
            by_seed: dict[int, list[float]] = {}
            for r in sel:
                by_seed.setdefault(int(r["seed"]), []).append(_float(r.get(key)))
            row[key] = nested_interval(by_seed)
        out.append(row)
    return out


def write_variant_summary(path: Path, study: str, rows: Sequence[Mapping[str, Any]]) -> Path:
    """summary.md: per variant, each metric's mean ± 95 % t interval over its training seeds."""
    lines = [f"# {study}: per variant, over its training seeds", "",
             "Mean ± 95 % t interval over the variant's training seeds (one run each; n = seeds; one seed: no",
             "interval). Each run's evaluation is one deterministic episode per trajectory on one plant seed, so",
             f"the spread is the training seeds'. Final reward: mean of a run's last {FINAL_WINDOW} training episodes.",
             "One row per run: summary.csv.", "",
             "| variant | " + " | ".join(head for _, head, _ in VARIANT_METRICS) + " | interval |",
             "|---|" + "---|" * (len(VARIANT_METRICS) + 1)]
    for v in variant_intervals(rows):
        cells = [format_interval(v[key].mean, v[key].half_width, digits) for key, _, digits in VARIANT_METRICS]
        kind = _kind([v[key] for key, _, _ in VARIANT_METRICS])
        lines.append(f"| {v['variant']} | " + " | ".join(cells) + f" | {kind} |")
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def _kind(intervals: Sequence[Interval]) -> str:
    """What a row's intervals are over (each metric's where they differ: a run without an evaluation)."""
    labels = [i.label if i.n > 1 else f"no interval (n={i.n})" for i in intervals]
    if len(set(labels)) == 1:
        return labels[0]
    return "; ".join(f"{head}: {label}" for (_, head, _), label in zip(VARIANT_METRICS, labels, strict=True))


def write_plots(folder: Path, study: str, metrics: Sequence[str], runs: Sequence[dict[str, Any]]) -> list[Path]:
    """One PNG per metric: each variant's mean over seeds and its 95 % band, per episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = folder / "plots"
    out_dir.mkdir(exist_ok=True)
    variants: dict[str, list[Path]] = {}
    for r in runs:
        variants.setdefault(r["variant"], []).append(Path(r["dir"]))
    written = []
    for metric in metrics:
        fig, ax = plt.subplots(figsize=(7.0, 4.0))
        for variant, dirs in variants.items():
            curves = [smooth(series(d, metric)) for d in dirs]
            curves = [c for c in curves if len(c)]
            if not curves:
                continue
            mean, low, high = mean_band(curves)
            x = np.arange(len(mean))
            line = ax.plot(x, mean, label=f"{variant} (n={len(curves)})")[0]
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set_xlabel("episode")
        ax.set_ylabel(_LABELS.get(metric, metric))
        ax.set_title(f"{study}: {_LABELS.get(metric, metric)} (mean over seeds, 95 % band; {SMOOTH}-episode "
                     "trailing mean)", fontsize=9)
        if metric == "lr":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / f"{study}_{metric}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
