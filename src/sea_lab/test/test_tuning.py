"""tune-pid's search: a toy objective's known optimum, constraints honoured, seeded; the margin check on the plant."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sea_agent.config import load_agent_config
from sea_agent.control.baselines import pid_factory
from sea_lab.tuning import BaselineObjective, GainSearch, Param, TuningError, Verdict, gain_margin

SPACE = [Param("kp_a_per_n", 1e-4, 1.0), Param("ki_a_per_n_s", 1e-5, 0.1)]


def toy(params: dict[str, float]) -> Verdict:
    """Unconstrained optimum at Kp 0.1, Ki 0.001; Kp above 0.02 'oscillates', so the answer is Kp 0.02."""
    kp, ki = params["kp_a_per_n"], params["ki_a_per_n_s"]
    cost = (math.log10(kp) + 1.0) ** 2 + (math.log10(ki) + 3.0) ** 2
    return Verdict(cost=cost, oscillating=kp > 0.02)


def test_search_finds_the_constrained_optimum_of_a_toy_objective() -> None:
    result = GainSearch(SPACE, toy, n_trials=80, seed=3).run()
    assert result.best_params is not None
    kp, ki = result.best_params["kp_a_per_n"], result.best_params["ki_a_per_n_s"]
    assert kp <= 0.02, "an infeasible candidate must never be the answer"
    assert abs(math.log10(kp) - math.log10(0.02)) < 0.15
    assert abs(math.log10(ki) + 3.0) < 0.3
    assert result.best.feasible and 0 < result.feasible_trials < 80


def test_search_is_reproducible_with_its_seed() -> None:
    a = GainSearch(SPACE, toy, n_trials=15, seed=7).run()
    b = GainSearch(SPACE, toy, n_trials=15, seed=7).run()
    c = GainSearch(SPACE, toy, n_trials=15, seed=8).run()
    assert [t.params for t in a.trials] == [t.params for t in b.trials]
    assert [t.params for t in a.trials] != [t.params for t in c.trials]


def test_no_feasible_candidate_gives_no_answer() -> None:
    result = GainSearch(SPACE, lambda p: Verdict(cost=1.0, estops=1), n_trials=4, seed=0).run()
    assert result.best_params is None and result.feasible_trials == 0


def test_bad_ranges_are_refused() -> None:
    with pytest.raises(TuningError, match="kp"):
        Param("kp", 0.0, 1.0)
    with pytest.raises(TuningError, match="n_trials"):
        GainSearch(SPACE, toy, n_trials=0)


def test_margin_check_on_the_plant_rejects_the_paper_gains_and_passes_a_gentle_pid() -> None:
    # The issue measured the paper's gains at a margin of about 1.3 on this simulator: x1.5 must fail.
    cfg = load_agent_config()
    objective = BaselineObjective(cfg, pid_factory(), seeds=[1], n_frequencies=1, seconds=40.0,
                                  check_frequencies_hz=(0.05,))
    paper = gain_margin(objective, {}, ladder=(1.0, 1.5))
    assert paper.margin < 1.5 and paper.failed_at <= 1.5 and paper.reason
    gentle = gain_margin(objective, {"kp_a_per_n": 0.004, "ki_a_per_n_s": 1e-5}, ladder=(1.0, 1.5))
    assert gentle.margin == 1.5 and math.isinf(gentle.failed_at)


def test_tune_pid_searches_on_the_plant_file_it_is_given(tmp_path, capsys) -> None:
    from sea_agent.control.baselines import read_provenance
    from sea_lab import tune_pid

    stand = Path(__file__).resolve().parents[3] / "config" / "stands" / "heavy-sticky.yaml"
    common = ["--trials", "2", "--frequencies", "1", "--plant-seeds", "5", "--episode-seconds", "3"]
    costs = {}
    for name, extra in (("nominal", []), ("stand", ["--plant", str(stand)])):
        out = tmp_path / f"{name}.yaml"
        assert tune_pid.main([*common, *extra, "--out", str(out)]) == 0
        prov = read_provenance(out)
        costs[name] = prov["mean_mae_n"]
        assert prov["plant_file"] == (str(stand) if extra else "config/sim.yaml")
    assert costs["nominal"] != costs["stand"]  # the same two candidates, scored on another plant
    capsys.readouterr()
    assert tune_pid.main([*common, "--plant", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "x.yaml")]) == 2
    assert "--plant: no such file" in capsys.readouterr().err
    assert tune_pid.main([*common, "--plant", str(stand)]) == 2  # would overwrite config/pid_tuned.yaml
    assert "--plant needs --out" in capsys.readouterr().err
