"""compare on a tiny (untrained) checkpoint and every baseline; bad input in one line; the evaluation conditions."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from sea_agent.config import load_agent_config, to_flat_dict
from sea_agent.control.baselines import gains_to_params, write_params
from sea_agent.control.pid import PidGains
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.learner import Learner
from sea_agent.sim.env import EnvConfig, load_plant
from sea_agent.sim.inprocess import run_controller_episode
from sea_agent.sim.scenarios import PERTURBED_FIELDS, EvalCore, Outcome, perturbed_plant
from sea_lab import compare
from sea_task.trajectory import SineTrajectory

CFG = load_agent_config()


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("run")
    state = Learner(CFG).state_dict()
    for completed in (0, 3):
        ckpt.save(run / "checkpoints", ckpt.TrainerState(learner=state, completed=completed,
                                                         config=to_flat_dict(CFG)))
    return run


@pytest.fixture()
def config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A tuned PID and a DOB file as tune-pid writes them (hand-set values: no search in a unit test)."""
    folder = tmp_path / "config"
    g = PidGains(kp_a_per_n=0.008, ki_a_per_n_s=1e-4, kd_a_s_per_n=0.0, error_filter_hz=1.5)
    write_params(folder / "pid_tuned.yaml", gains_to_params(g), {"trials": 0}, "test")
    write_params(folder / "pid_dob.yaml", {**gains_to_params(g), "dob.q_cutoff_hz": 3.0, "dob.q_order": 2,
                                           "dob.model_a": [-0.98], "dob.model_b": [5.0]}, {}, "test")
    monkeypatch.setenv("SEA_CONFIG_DIR", str(folder))
    return folder


def test_compare_writes_one_row_per_controller_and_condition(run_folder: Path, config_dir: Path,
                                                             tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    rc = compare.main(["--policies", str(run_folder), "--baselines", "paper-pid,tuned-pid,dob", "--seeds", "2",
                       "--episode-seconds", "1.5", "--trajectories", "sine 0.1,chirp", "--out", str(out)])
    assert rc == 0
    with open(out / "table.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 8, "4 controllers x 2 trajectories x (offset or not) x (perturbed plant or not)"
    assert {r["controller"] for r in rows} == {f"ppo:{run_folder.name}", "paper-pid", "tuned-pid", "dob"}
    for r in rows:
        assert int(r["episodes"]) == 2 and int(r["plant_seeds"]) == 2
        assert float(r["mae_n"]) > 0.0 and float(r["mae_ci95_n"]) >= 0.0
        chirp_bins = [float(r[n]) for n in compare.bin_names()]
        assert all(np.isfinite(chirp_bins)) == (r["trajectory"] == "chirp")
    # The controllers differ, so their rows do (a compare that ran one controller four times would not).
    nominal_sine = {r["controller"]: float(r["mae_n"]) for r in rows if r["condition"] == "sine 0.1"}
    assert len(set(nominal_sine.values())) == 4
    md = (out / "table.md").read_text()
    assert "compare --policies" in md and "| dob | chirp, offset 0.1 rad, perturbed plant |" in md
    for fig in ("fig5a_tracking_0.1hz.png", "fig5b_chirp.png", "fig5c_error_vs_frequency.png"):
        assert (out / fig).stat().st_size > 1000


def test_an_unknown_baseline_is_refused_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert compare.main(["--baselines", "paper-pid,lqr", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'lqr'" in err and "paper-pid" in err


def test_a_checkpoint_of_another_observation_layout_is_refused(run_folder: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    state = ckpt.load(ckpt.resolve(run_folder))
    policy = dict(state.learner["policy"])
    first = next(k for k, v in policy.items() if k.endswith("weight") and v.ndim == 2)
    policy[first] = policy[first].new_zeros((policy[first].shape[0], 7))  # 7 observations, not 5
    state.learner = {**state.learner, "policy": policy}
    bad = ckpt.save(tmp_path / "other", state)
    assert compare.main(["--policies", str(bad), "--baselines", "", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "7 observations" in err and str(bad) in err


def test_encoder_offset_shifts_what_the_controller_and_supervisor_see() -> None:
    seen: list[float] = []

    def zero(obs: np.ndarray) -> float:
        seen.append(float(obs[0]))
        return 0.0

    cfg = CFG.replace(formulation={"episode_seconds": 0.2})
    for offset in (0.0, 0.1):
        seen.clear()
        core = EvalCore(cfg, EnvConfig(seed=1), SineTrajectory(0.1), encoder_offset_rad=offset)
        run_controller_episode(core, zero)
        assert np.mean(seen) == pytest.approx(offset, abs=2e-3)


def test_perturbed_plants_stay_within_20_percent_and_follow_their_seed() -> None:
    base = load_plant()
    a, b, c = perturbed_plant(base, 1), perturbed_plant(base, 1), perturbed_plant(base, 2)
    assert a == b and a != c
    for name in PERTURBED_FIELDS:
        ratio = getattr(a, name) / getattr(base, name)
        assert 0.8 <= ratio <= 1.2


# Student's t 0.975 quantiles in closed form (1 and 2 degrees of freedom): the definition, not compare's table.
T975_DOF1 = math.tan(math.pi * (0.975 - 0.5))
T975_DOF2 = (2 * 0.975 - 1) / math.sqrt(2 * 0.975 * (1 - 0.975))


def scored(mae_n: float, overshoot_pct: float) -> Outcome:
    return Outcome(mae_n=mae_n, rmse_n=mae_n, max_overshoot_pct=overshoot_pct, max_abs_force_n=50.0, estop=False,
                   boundary_hits=0, boundary_steps=0, steps=100, hf_error_rms_n=0.0)


@pytest.fixture()
def nested_rows() -> list[compare.Row]:
    """A PPO contender of 2 training seeds x 3 plant seeds and a baseline of 3 plant seeds, one condition."""
    cond = compare.Condition("sine 0.1")
    ppo = {0: [(4.0, 40.0), (5.0, 50.0), (9.0, 30.0)], 1: [(10.0, 80.0), (12.0, 70.0), (11.0, 90.0)]}
    rows = [compare.Row("ppo", cond, compare.EVAL_SEED + j, i, scored(m, o))
            for i, episodes in ppo.items() for j, (m, o) in enumerate(episodes)]
    rows += [compare.Row("pid", cond, compare.EVAL_SEED + j, 0, scored(m, o))
             for j, (m, o) in enumerate([(6.0, 20.0), (7.0, 25.0), (9.5, 60.0)])]
    return rows


def test_a_policy_group_s_interval_is_over_its_training_seeds(nested_rows: list[compare.Row]) -> None:
    ppo, pid = compare.summarise(nested_rows)
    seed_mae = np.array([np.mean([4.0, 5.0, 9.0]), np.mean([10.0, 12.0, 11.0])])
    seed_overshoot = np.array([np.mean([40.0, 50.0, 30.0]), np.mean([80.0, 70.0, 90.0])])
    assert ppo["interval"] == "training seeds (n=2)" and ppo["episodes"] == 6
    assert ppo["mae_n"] == pytest.approx(seed_mae.mean())
    assert ppo["mae_ci95_n"] == pytest.approx(T975_DOF1 * seed_mae.std(ddof=1) / math.sqrt(2), rel=1e-4)
    assert ppo["max_overshoot_ci95_pct"] == pytest.approx(
        T975_DOF1 * seed_overshoot.std(ddof=1) / math.sqrt(2), rel=1e-4)
    # A baseline is one "training seed": its interval is over the plant seeds.
    pid_mae = np.array([6.0, 7.0, 9.5])
    assert pid["interval"] == "plant seeds (n=3)"
    assert pid["mae_n"] == pytest.approx(pid_mae.mean())
    assert pid["mae_ci95_n"] == pytest.approx(T975_DOF2 * pid_mae.std(ddof=1) / math.sqrt(3), rel=1e-4)


def test_the_tables_say_which_interval_each_row_has(nested_rows: list[compare.Row], tmp_path: Path) -> None:
    compare.write_tables(compare.summarise(nested_rows), tmp_path, "compare --test")
    with open(tmp_path / "table.csv") as fh:
        by_name = {r["controller"]: r for r in csv.DictReader(fh)}
    assert by_name["ppo"]["interval"] == "training seeds (n=2)" and by_name["pid"]["interval"] == "plant seeds (n=3)"
    md = (tmp_path / "table.md").read_text()
    assert "training seeds" in md.split("|")[0] and "plant seeds" in md.split("|")[0]  # the header text
    assert "| ppo | sine 0.1 | 6 |" in md and "| training seeds (n=2) |" in md and "| plant seeds (n=3) |" in md
