"""compare --through-graph: the episodes' bring-ups, scoring from bags, and one episode end to end on the graph."""

from __future__ import annotations

import csv
import itertools
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from synthetic import record, synthetic_episode_messages

from sea_agent.config import load_agent_config
from sea_agent.control.baselines import baseline_controller
from sea_agent.sim.env import load_plant
from sea_agent.sim.scenarios import PERTURBED_FIELDS, perturbed_plant, run_baseline
from sea_bringup.bringup import parse_args
from sea_lab import compare, graph_compare
from sea_lab.graph_compare import GraphCompareError, bag_outcome, plan_episodes, ros_float
from sea_msgs.msg import SafetyStatus
from sea_task.trajectory import SineTrajectory

CFG = load_agent_config()


def sim_values(argv: list[str]) -> dict[str, str]:
    return dict(a.split(":=", 1) for prev, a in itertools.pairwise(argv) if prev == "--sim-param")


def test_each_episode_is_a_bringup_with_the_conditions_in_the_simulator(tmp_path: Path) -> None:
    s = compare.setup(["--baselines", "paper-pid,dob", "--trajectories", "chirp", "--seeds", "2",
                       "--episode-seconds", "30", "--out", str(tmp_path), "--through-graph"])
    episodes = plan_episodes(s)
    assert len(episodes) == 2 * 4 * 2  # contenders x (offset x perturbed) x plant seeds
    assert len({e.folder for e in episodes}) == len(episodes)
    ep = next(e for e in episodes if e.contender == "dob" and e.condition.perturbed
              and e.condition.encoder_offset_rad and e.plant_seed == compare.EVAL_SEED + 1)
    assert ep.argv[1:6] == ["-m", "sea_bringup", "evaluate", "--agent", "pid"]
    assert "--controller dob --trajectory chirp --episodes 1 --episode-seconds 30" in " ".join(ep.argv)
    sim = sim_values(ep.argv)
    assert sim["seed"] == str(compare.EVAL_SEED + 1) and float(sim["encoder_offset_rad"]) == 0.1
    plant = perturbed_plant(load_plant(), compare.EVAL_SEED + 1)
    assert {f"plant.{n}" for n in PERTURBED_FIELDS} <= set(sim)
    assert all(float(sim[f"plant.{n}"]) == getattr(plant, n) for n in PERTURBED_FIELDS)  # exact
    nominal = next(e for e in episodes if e.contender == "paper-pid" and not e.condition.perturbed
                   and not e.condition.encoder_offset_rad)
    assert "--gains paper" in " ".join(nominal.argv)
    assert set(sim_values(nominal.argv)) == {"seed", "encoder_offset_rad"}
    # The bring-up keeps its own options and hands the node's on whole (pid's --controller dob included).
    args, rest = parse_args(ep.argv[3:])
    assert (args.mode, args.agent, args.free_ports) == ("evaluate", "pid", True)
    assert rest == ["--controller", "dob", "--trajectory", "chirp", "--episodes", "1", "--episode-seconds", "30",
                    "--out", str(ep.folder)]


@pytest.mark.parametrize(("value", "text"), [(0.1, "0.1"), (5e-06, "5.0e-06"), (4e6, "4000000.0"), (0.0, "0.0")])
def test_floats_reach_ros_as_numbers(value: float, text: str) -> None:
    assert ros_float(value) == text and float(text) == value


def test_a_bag_is_scored_as_in_process_episodes_are(tmp_path: Path) -> None:
    boundary, armed = SafetyStatus.STATE_BOUNDARY, SafetyStatus.STATE_ARMED
    messages = synthetic_episode_messages(0, trajectory="sine 0.10 Hz", seconds=3.0, lag_s=0.3, noise_n=2.0,
                                          source="pid", safety_states=[(0.0, armed), (0.5, boundary),
                                                                       (0.8, armed), (1.5, boundary), (2.0, armed)])
    record(tmp_path / "bags", [messages])
    end = messages[-1][2]
    o = bag_outcome(tmp_path / "bags" / "episode_00000", CFG, SineTrajectory(0.1))
    assert o.steps == end.steps == 300
    assert o.mae_n == pytest.approx(end.mae_n, rel=1e-12)  # the same ticks, the same metric
    assert o.boundary_hits == 2 and not o.estop
    assert o.frequency_hz is not None and np.allclose(o.frequency_hz, 0.1)


def test_a_bag_that_lacks_ticks_of_its_episode_is_refused(tmp_path: Path) -> None:
    messages = synthetic_episode_messages(0, seconds=2.0, source="pid")
    dropped = [m for i, m in enumerate(messages) if not (m[0] == "/sea/force" and i < 200)]
    record(tmp_path / "bags", [dropped])
    with pytest.raises(GraphCompareError, match=r"ticks with F_d and F, the episode had 200"):
        bag_outcome(tmp_path / "bags" / "episode_00000", CFG, SineTrajectory(0.1))


@pytest.mark.parametrize("args", [["--baselines", "paper-pid,lqr"], ["--baselines", "", "--policies", "nope.pt"]])
def test_bad_input_exits_2_in_one_line_in_this_mode_too(args: list[str], tmp_path: Path, ros_executable,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    # compare refuses before it becomes the graph loop; the loop itself refuses the same way.
    compare_exe = str(ros_executable("sea_lab", "compare"))
    argv = [*args, "--through-graph", "--out", str(tmp_path / "o")]
    done = subprocess.run([compare_exe, *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert graph_compare.main(argv) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "graph").exists()  # nothing was started


# Tolerance of the end-to-end test, |bag MAE - in-process MAE| on this 8 s episode (tuned PID, the chirp
# 0.05 -> 0.35 Hz over the 8 s, plant seed 777000; in-process 9.45 N). Measured on this machine
# (docs/baselines.md, "Through the graph"): five graph runs of this very episode gave 9.30-9.66 N, graph -
# in-process -0.15 .. +0.21 N (and six of the 0.1 Hz sine -0.05 .. -0.30 N): the graph's own run-to-run
# spread (each run starts its episode at another tick of sea_sim's noise stream; packet loss and the LLC's
# command latency are the graph's alone), like the in-process spread over plant seeds (9.45-9.69 N).
# 1.0 N is over 3x the largest difference seen. What it catches: another controller on the graph (the DOB:
# 10.7-14.2 N in-process on this chirp), another chirp (duration, band) or a mis-scored bag. What it does
# not: the paper's gains, which on the graph sometimes oscillate (16.2 N) and sometimes not (9.2 N).
MAE_TOLERANCE_N = 1.0


@pytest.mark.graph
def test_through_graph_scores_from_the_bag_what_the_in_process_run_gives(tmp_path: Path, ros_executable) -> None:
    out = tmp_path / "cmp"
    argv = [str(ros_executable("sea_lab", "compare")), "--through-graph", "--baselines", "tuned-pid",
            "--trajectories", "chirp", "--conditions", "nominal", "--seeds", "1", "--episode-seconds", "8",
            "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600, env={**os.environ})
    assert done.returncode == 0, done.stdout + done.stderr
    with open(out / "table.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["controller"], r["condition"], r["episodes"]) for r in rows] == [("tuned-pid", "chirp", "1")]
    assert "--through-graph" in (out / "table.md").read_text()
    bag = out / "graph" / "tuned-pid" / "chirp" / f"seed-{compare.EVAL_SEED}" / "bags" / "episode_00000"
    chirp = compare.make_trajectory("chirp", CFG, 8.0)
    graph = bag_outcome(bag, CFG, chirp)
    assert float(rows[0]["mae_n"]) == pytest.approx(graph.mae_n, rel=1e-3)  # the table is the bag's (4 digits)
    assert graph.steps == 800 and not graph.estop
    in_process = run_baseline(CFG, baseline_controller("tuned-pid")(), chirp, compare.EVAL_SEED, seconds=8.0)
    assert abs(graph.mae_n - in_process.mae_n) <= MAE_TOLERANCE_N, (graph.mae_n, in_process.mae_n)
    # Every bring-up process is gone: no /current_cmd writer is left for the next graph.
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps
