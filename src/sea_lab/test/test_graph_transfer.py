"""transfer --through-graph: the stand episodes of the base and a fine-tuned residual through the node graph."""

from __future__ import annotations

import csv
import os
import subprocess
from pathlib import Path

import pytest
import yaml

from sea_agent.config import load_agent_config
from sea_agent.sim.scenarios import run_policy
from sea_lab.compare import load_policy
from sea_lab.transfer import EVAL_SEED, Trial, evaluate_controller
from sea_lab.transfer_graph import graph_argv, stand_sim_params
from sea_sim.plant import load_plant_params
from sea_task.trajectory import training_trajectory

STAND = Path(__file__).resolve().parents[3] / "config" / "stands" / "soft-beam.yaml"
EPISODE_S = 3.0


def test_the_stand_and_the_seed_reach_the_simulator_and_the_nodes(tmp_path: Path) -> None:
    stand = load_plant_params(STAND)
    params = dict(p.split(":=", 1) for p in stand_sim_params(stand, 3))
    assert params.pop("seed") == "3"
    # Exactly the fields the stand changes, at their exact values.
    assert params == {"plant.beam_stiffness_n_per_m": "2500000.0", "plant.pendulum_mass_kg": "17.0",
                      "plant.lever_arm_m": "0.15", "plant.current_time_constant_s": "0.0015"}
    trial = Trial(stand, load_agent_config(), 30, 60.0, 60.0, tmp_path / "pre",
                  {"lr": 1e-5, "obs_stats": "restart", "critic_warmup_updates": 2})
    argv = graph_argv("pretrained-residual", 3, trial, tmp_path / "run")
    text = " ".join(argv)
    assert argv[1:4] == ["-m", "sea_bringup", "train"] and "--sim-param plant.lever_arm_m:=0.15" in text
    assert (f"--episodes 30 --episode-seconds 60 --seed 3 --checkpoint-every 1 --run-dir {tmp_path / 'run'} "
            f"--residual tuned-pid --init-from {tmp_path / 'pre' / 'residual-s3'} --obs-stats restart "
            "--critic-warmup 2 --finetune-lr 1e-05") in text
    base = " ".join(graph_argv("base", 3, trial, tmp_path / "b"))
    assert "evaluate --agent pid" in base and "--gains tuned --trajectory training --seed 3" in base


@pytest.mark.graph
def test_transfer_through_the_graph_scores_what_the_stand_ran(tmp_path: Path, ros_executable,
                                                              tiny_pretraining) -> None:
    out = tmp_path / "trial"
    argv = [str(ros_executable("sea_lab", "transfer")), "--stand", str(STAND), "--methods",
            "base,pretrained-residual", "--stand-episodes", "2", "--seeds", "1", "--episode-seconds",
            str(EPISODE_S), "--eval-seconds", str(EPISODE_S), "--pretrained", str(tiny_pretraining),
            "--through-graph", "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600, env={**os.environ})
    assert done.returncode == 0, done.stdout + done.stderr
    with open(out / "curves.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["method"], r["stand_episode"]) for r in rows] == [
        ("base", "1"), ("base", "2"), ("pretrained-residual", "1"), ("pretrained-residual", "2")]
    assert all(r["estops"] == "0" for r in rows)
    assert yaml.safe_load((out / "trial.yaml").read_text())["through_graph"] is True
    cfg = load_agent_config()
    for method in ("base", "pretrained-residual"):
        run = out / "graph" / method / "seed-1" / "run"
        with open(run / "episodes.csv") as fh:
            episodes = list(csv.DictReader(fh))
        # Both nodes followed the sines a trainer of seed 1 draws, and the rows are theirs.
        form = cfg.replace(formulation={"seed": 1, "episode_seconds": EPISODE_S}).formulation
        assert [e["trajectory"] for e in episodes] == [training_trajectory(form, k)[0].label for k in range(2)]
        mine = [r for r in rows if r["method"] == method]
        assert [float(r["mae_train_n"]) for r in mine] == pytest.approx([float(e["mae_n"]) for e in episodes],
                                                                        abs=1e-4)
        assert (run / "bags" / "episode_00001").is_dir()
    # The sea_sim of each bring-up ran the stand, not config/sim.yaml's plant.
    for method in ("base", "pretrained-residual"):
        log = (out / "graph" / method / "seed-1" / "bringup.log").read_text()
        assert "plant.beam_stiffness_n_per_m:=2500000.0" in log and "-p seed:=1" in log
    # The last row's off-budget figures are the final checkpoint's policy, scored in-process on the stand.
    (ckpt_path,) = sorted((out / "graph" / "pretrained-residual" / "seed-1" / "run" / "checkpoints").glob("*.pt"))[-1:]
    _, policy, pcfg = load_policy(str(ckpt_path), cfg)
    assert pcfg.formulation.residual_base == "tuned-pid"
    trial = Trial(load_plant_params(STAND), cfg, 2, EPISODE_S, EPISODE_S)
    chirp, sine = evaluate_controller(trial, lambda traj, secs: run_policy(pcfg, policy, traj, EVAL_SEED, secs,
                                                                 plant=trial.stand))
    last = rows[-1]
    assert (float(last["mae_chirp_n"]), float(last["mae_sine_0p1hz_n"])) == pytest.approx((chirp, sine), abs=1e-4)
    # An in-process resume of this folder is refused: its rows came through the graph.
    again = subprocess.run([a for a in argv if a != "--through-graph"], capture_output=True, text=True,
                           timeout=120, env={**os.environ})
    assert again.returncode == 2 and "through_graph" in again.stderr, again.stderr
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps  # every bring-up process is gone
