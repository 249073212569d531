"""A study's summaries: summary.csv per run, summary.md and the plots' band over each variant's training seeds."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from sea_lab.study_report import mean_band, variant_intervals, write_summary

# Student's t 0.975 quantiles in closed form (1 and 2 degrees of freedom): the definition, not the code's table.
T975_DOF1 = math.tan(math.pi * (0.975 - 0.5))
T975_DOF2 = (2 * 0.975 - 1) / math.sqrt(2 * 0.975 * (1 - 0.975))


def fake_run(folder: Path, rewards: list[float]) -> Path:
    """A run folder with the trainer's episodes.csv and updates.csv columns that the summary reads."""
    folder.mkdir(parents=True)
    with (folder / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "episode_reward"])
        w.writerows(enumerate(rewards))
    with (folder / "updates.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "kl", "entropy"])
        w.writerows((i, 0.01, -1.0) for i in range(len(rewards)))
    return folder


@pytest.fixture()
def study(tmp_path: Path) -> tuple[Path, list[dict]]:
    """Variant "filter" of 3 training seeds, variant "single" of one; each run evaluated once per trajectory."""
    sine_n = {("filter", 1): 9.8, ("filter", 2): 11.7, ("filter", 3): 4.4, ("single", 1): 4.9}
    runs = []
    for (variant, seed), mae_n in sine_n.items():
        run_dir = fake_run(tmp_path / f"{variant}-s{seed}", [-2.0 * seed, -1.0 * seed])
        runs.append({"variant": variant, "seed": seed, "dir": run_dir, "train_wall_s": 1.0,
                     "eval": {"mae_sine_0p1hz_n": mae_n, "mae_chirp_n": mae_n + 1.0}})
    return tmp_path, runs


def test_a_variant_s_interval_is_over_its_training_seeds(study: tuple[Path, list[dict]]) -> None:
    folder, runs = study
    write_summary(folder, "demo", runs)
    with (folder / "summary.csv").open(newline="") as f:
        per_run = list(csv.DictReader(f))
    assert [(r["variant"], r["seed"]) for r in per_run] == [(r["variant"], str(r["seed"])) for r in runs]
    filt, single = variant_intervals(per_run)
    sine = np.array([9.8, 11.7, 4.4])
    assert filt["variant"] == "filter" and filt["seeds"] == 3
    assert filt["mae_sine_0p1hz_n"].label == "training seeds (n=3)"
    assert filt["mae_sine_0p1hz_n"].mean == pytest.approx(sine.mean())
    assert filt["mae_sine_0p1hz_n"].half_width == pytest.approx(T975_DOF2 * sine.std(ddof=1) / math.sqrt(3), rel=1e-4)
    final = np.array([-1.5, -3.0, -4.5])  # each run's mean of its last episodes (all 2 of them here)
    assert filt["final_reward"].mean == pytest.approx(final.mean())
    assert filt["final_reward"].half_width == pytest.approx(T975_DOF2 * final.std(ddof=1) / math.sqrt(3), rel=1e-4)
    assert single["seeds"] == 1 and math.isnan(single["mae_chirp_n"].half_width)

    md = (folder / "summary.md").read_text()
    assert "over the variant's training seeds" in md
    half = T975_DOF2 * sine.std(ddof=1) / math.sqrt(3)
    assert "| filter | -3.00 ± " in md and f"| {sine.mean():.1f} ± {half:.1f} |" in md
    assert md.rstrip().endswith("| single | -1.50 | 4.9 | 5.9 | no interval (n=1) |")
    assert "training seeds (n=3) |" in md


def test_a_run_without_an_evaluation_is_left_out_of_that_metric_and_the_row_says_so(
        study: tuple[Path, list[dict]]) -> None:
    folder, runs = study
    runs[2]["eval"] = None  # filter-s3: interrupted before its evaluation
    write_summary(folder, "demo", runs)
    md = (folder / "summary.md").read_text()
    assert "final reward: training seeds (n=3); MAE sine 0.1 Hz [N]: training seeds (n=2)" in md


def test_the_plots_band_is_the_t_interval_over_the_runs() -> None:
    curves = [np.array([1.0, 2.0, 4.0]), np.array([3.0, 2.0, 10.0])]  # two training seeds' curves
    mean, low, high = mean_band(curves)
    data = np.stack(curves)
    half = T975_DOF1 * data.std(0, ddof=1) / math.sqrt(2)
    np.testing.assert_allclose(mean, data.mean(0))
    np.testing.assert_allclose(high - mean, half, rtol=1e-4)
    np.testing.assert_allclose(mean - low, half, rtol=1e-4)
