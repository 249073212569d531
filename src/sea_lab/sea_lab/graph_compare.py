"""`ros2 run sea_lab compare --through-graph ...`: compare's episodes through the node graph, scored from bags.

The loop uses compare's plan, scoring and tables, the bags (sea_data) and a bring-up of the whole graph,
started as a process: ``python -m sea_bringup evaluate`` once per episode (the stand in
lockstep simulated time, the recorder, and the controller's own node: ``pid --gains paper|tuned``,
``pid --controller dob`` or ``evaluate --checkpoint CKPT``). ``compare --through-graph`` checks its
command line and then becomes ``python -m sea_lab.graph_compare`` with the same arguments.

Per episode (contender x condition x plant seed x training seed), in OUT/graph/<contender>/<condition>/
seed-<seed>[-train-<i>]/: the plant seed is sea_sim's ``seed`` (its noise, events and packet loss), the
encoder offset is sea_sim's ``encoder_offset_rad``, the perturbed plant is ``scenarios.perturbed_plant``'s
values as sea_sim's ``plant.*`` parameters; the bag (bags/episode_00000) is read by
``sea_data.dataset.load_episode`` and scored by ``scenarios.trace_outcome`` (``reward.episode_metrics``),
so the rows go to the same ``compare.report`` as the in-process ones. The bring-up's log is bringup.log.

Every exit path stops the graph: Ctrl-C, SIGTERM, SIGHUP, a timeout or an error while a bring-up runs
sends it SIGINT (its own ordered stop: controller, recorder, supervisor, driver, simulator) and waits,
then SIGTERM, then SIGKILL (its nodes then get SIGINT from the kernel: the bring-up's parent-death signal).

API: ``GraphEpisode``, ``plan_episodes(setup) -> list[GraphEpisode]``, ``run_bringup(argv, log_path,
timeout_s)``, ``bag_outcome(bag, cfg, trajectory) -> Outcome``, ``evaluate_through_graph(setup) ->
list[Row]``, ``main(argv)``.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sea_agent.config import AgentConfig
from sea_agent.control.baselines import PID_NODE_OPTIONS
from sea_agent.sim.env import Trajectory, load_plant
from sea_agent.sim.scenarios import PERTURBED_FIELDS, Outcome, perturbed_plant, trace_outcome
from sea_common.spin import restore_sigint
from sea_data.bags import BagError, find_bag_dirs
from sea_data.dataset import RecordedEpisode, load_episode
from sea_lab.compare import CompareError, Condition, Row, Setup, make_trajectory, report, setup
from sea_msgs.msg import CurrentCommand, SafetyStatus

EXIT_INTERRUPTED = 130
STARTUP_ALLOWANCE_S = 240.0  # wall time for five node processes to start on a loaded 2-core machine
MIN_SPEED_X = 0.25  # an episode may run this slowly against real time before it counts as hung
STOP_GRACE_S = 60.0  # a bring-up's own ordered stop (its nodes' graces) before SIGTERM, then SIGKILL


class GraphCompareError(RuntimeError):
    """An episode through the graph failed (the bring-up, its bag); the message says which and where."""


@dataclass(frozen=True)
class GraphEpisode:
    """One episode of compare, as a bring-up command."""

    contender: str
    condition: Condition
    plant_seed: int
    train_index: int
    folder: Path
    argv: list[str]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")


def ros_float(value: float) -> str:
    """The exact float as a ROS parameter value: YAML reads ``5e-06`` as a string, ``5.0e-06`` as a number."""
    text = repr(float(value))
    if "." in text or not text[-1].isdigit():
        return text
    return text.replace("e", ".0e") if "e" in text else text + ".0"


def sim_parameters(condition: Condition, plant_seed: int) -> list[str]:
    """sea_sim's ``NAME:=VALUE`` for one condition and plant seed (the in-process episode's plant)."""
    params = [f"seed:={plant_seed}", f"encoder_offset_rad:={ros_float(condition.encoder_offset_rad)}"]
    if condition.perturbed:
        plant = perturbed_plant(load_plant(), plant_seed)
        params += [f"plant.{name}:={ros_float(getattr(plant, name))}" for name in PERTURBED_FIELDS]
    return params


def plan_episodes(s: Setup) -> list[GraphEpisode]:
    """Every contender x condition x plant seed (x training seed), in compare's order."""
    root = s.opts.out / "graph"
    seconds = f"{s.opts.episode_seconds:g}"
    episodes = []
    for cond in s.conditions:
        for c in s.contenders:
            if c.kind == "baseline":
                runs = [("pid", ["--max-restarts-per-hour", "0"], list(PID_NODE_OPTIONS[c.name]))]
            else:
                runs = [("evaluate", ["--max-restarts-per-hour", "0"], ["--checkpoint", path])
                        for path, _ in c.policies]
            for seed in s.seeds:
                for i, (agent, bringup_opts, node_opts) in enumerate(runs):
                    folder = root / _slug(c.name) / _slug(cond.label) / (
                        f"seed-{seed}" + (f"-train-{i}" if len(runs) > 1 else ""))
                    sim = [a for p in sim_parameters(cond, seed) for a in ("--sim-param", p)]
                    argv = [sys.executable, "-m", "sea_bringup", "evaluate", "--agent", agent,
                            "--free-ports", "--no-console", *bringup_opts, *sim, *node_opts,
                            "--trajectory", *cond.trajectory.split(), "--episodes", "1",
                            "--episode-seconds", seconds, "--out", str(folder)]
                    episodes.append(GraphEpisode(c.name, cond, seed, i, folder, argv))
    return episodes


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """The bring-up's own ordered stop (SIGINT), then SIGTERM, then SIGKILL to its process group."""
    for sig, wait_s in ((signal.SIGINT, STOP_GRACE_S), (signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
        if proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            if sig == signal.SIGKILL:
                os.killpg(proc.pid, sig)  # its own session: the bring-up and whatever it left
            else:
                proc.send_signal(sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(wait_s)


def run_bringup(argv: Sequence[str], log_path: Path, timeout_s: float) -> int:
    """Run one bring-up to its end (its output to log_path); returns its exit status.

    Raises:
        GraphCompareError: it ran past timeout_s (it was stopped first).
    """
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)  # our Ctrl-C reaches it once, from _stop
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            _stop(proc)
            raise GraphCompareError(f"the bring-up ran past {timeout_s:.0f} s and was stopped "
                                    f"(its log: {log_path})") from None
        except BaseException:  # Ctrl-C, SIGTERM, SIGHUP (KeyboardInterrupt here), anything else
            _stop(proc)
            raise


def boundary_entries(ep: RecordedEpisode) -> int:
    state = ep.safety.get("state", np.zeros(0, np.int64))
    inside = state == SafetyStatus.STATE_BOUNDARY
    return int(np.sum(inside[1:] & ~inside[:-1]) + (1 if len(inside) and inside[0] else 0))


def bag_outcome(bag: Path, cfg: AgentConfig, trajectory: Trajectory, keep_trace: bool = True) -> Outcome:
    """The episode's Outcome from its bag: the ticks the controller acted on (F_d published) and their F.

    The node scores step t on tick t + 1 (F_d(t + 1), F[t + 1]); the bag holds ticks 0 .. N - 1 with
    the F_d of each, so the pairs are shifted by one tick against the node's END summary (one of N
    pairs differs). E-stop: the END event says terminated, or the supervisor went to ESTOP;
    boundary hits: entries into BOUNDARY on /safety/status; boundary steps: ticks whose /current_cmd
    is the restoring current.

    Raises:
        GraphCompareError: no END in the bag, or the bag lacks ticks of the episode.
    """
    try:
        ep = load_episode(bag)
    except BagError as exc:
        raise GraphCompareError(f"{bag}: {exc}") from exc
    end = ep.end
    if end is None:
        raise GraphCompareError(f"{bag}: no END or ABORT event: the episode did not finish")
    desired, force = ep.ticks["desired_force_n"], ep.ticks["force_n"]
    acted = np.isfinite(desired) & np.isfinite(force)
    if int(acted.sum()) != int(end["steps"]):
        raise GraphCompareError(f"{bag}: {int(acted.sum())} ticks with F_d and F, the episode had {end['steps']} "
                                "(the recorder missed some: see its bringup.log)")
    estop = str(end["end_reason"]).startswith("terminated") or bool(
        np.any(ep.safety.get("state", np.zeros(0)) == SafetyStatus.STATE_ESTOP))
    boundary_steps = int(np.sum(ep.ticks["limit"][acted] == CurrentCommand.LIMIT_BOUNDARY))
    return trace_outcome(cfg.formulation, trajectory, desired[acted], force[acted], estop, boundary_entries(ep),
                         boundary_steps, first_step=0, keep_trace=keep_trace)


def episode_timeout_s(seconds: float) -> float:
    return STARTUP_ALLOWANCE_S + seconds / MIN_SPEED_X


def evaluate_through_graph(s: Setup, log: Callable[[str], None] = print) -> list[Row]:
    """Every planned episode through its own bring-up, scored from its bag; GraphCompareError on a failure."""
    rows: list[Row] = []
    t0 = time.perf_counter()
    for ep in plan_episodes(s):
        if ep.folder.exists():
            shutil.rmtree(ep.folder)  # this folder is ours: a rerun starts its episode afresh
        ep.folder.mkdir(parents=True)
        started = time.perf_counter()
        log_path = ep.folder / "bringup.log"
        status = run_bringup(ep.argv, log_path, episode_timeout_s(s.opts.episode_seconds))
        if status != 0:
            raise GraphCompareError(f"{ep.contender} | {ep.condition.label} | seed {ep.plant_seed}: the bring-up "
                                    f"exited with {status} (its log: {log_path})")
        bags = [b for b in find_bag_dirs([ep.folder]) if b.name.startswith("episode_")]
        if len(bags) != 1:
            raise GraphCompareError(f"{ep.folder}: {len(bags)} episode bags, expected 1 (its log: {log_path})")
        cfg = next(c.cfg for c in s.contenders if c.name == ep.contender) or s.cfg
        traj = make_trajectory(ep.condition.trajectory, cfg, s.opts.episode_seconds)
        outcome = bag_outcome(bags[0], cfg, traj)
        rows.append(Row(ep.contender, ep.condition, ep.plant_seed, ep.train_index, outcome))
        log(f"{ep.contender:>12} | {ep.condition.label:<40} | seed {ep.plant_seed} | MAE {outcome.mae_n:6.1f} N | "
            f"e-stop {int(outcome.estop)} | {time.perf_counter() - started:.0f} s (total "
            f"{time.perf_counter() - t0:.0f} s) | {bags[0]}")
    return rows


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m sea_lab.graph_compare` (= `ros2 run sea_lab compare --through-graph`); 0, 1, 2 or 130."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        s = setup(argv)
    except CompareError as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    if not s.opts.through_graph:
        s.command += " --through-graph"
    restore_sigint()
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        rows = evaluate_through_graph(s)
    except GraphCompareError as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("compare: interrupted: the graph was stopped; no table written", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    # Fig. 5a from the graph's own episodes only (no in-process run of a PPO run's checkpoint series).
    report(rows, s, max_checkpoints=0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
