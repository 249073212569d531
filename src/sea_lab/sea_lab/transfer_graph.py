"""`transfer --through-graph`: the stand episodes of a method and seed through the node graph.

One bring-up per (method, seed), started as a process (``graph_compare.run_bringup``: every exit path stops
the graph), the stand in lockstep simulated time with the held-out plant as sea_sim's ``plant.*`` parameters
and the training seed as its ``seed``:

- a learning method: ``python -m sea_bringup train`` with the trainer's ``--episodes N --seed S
  --checkpoint-every 1`` (plus ``--residual tuned-pid`` and ``--init-from PRETRAIN/<variant>-s<S>`` with
  the fine-tuning options, as the method needs);
- ``base``: ``python -m sea_bringup evaluate --agent pid --gains tuned --trajectory training --seed S``: the
  base controller on the sines a trainer of that seed would draw.

The rows come from what the graph wrote: the episode's own figures from the node's episodes.csv (mae_n,
max_overshoot_pct, an e-stop when it ended terminated), its boundary entries from its bag; every stand
episode counts, aborted ones too. The off-budget evaluations are the in-process ones of ``transfer``: for a
learner, after stand episode k, the deterministic policy of its newest checkpoint with at most k learned
episodes, on the stand with plant seed EVAL_SEED (NaN if none is that old). The search of ``tuned-pid`` runs in-process.

The run of a job is DIR/graph/<method>/seed-<S>/ (the node's run folder ``run/`` with its bags, and
``bringup.log``); a job that reruns starts its folder afresh.
"""

from __future__ import annotations

import csv
import math
import shutil
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from sea_agent.config import AgentConfig
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.sim.env import load_plant
from sea_agent.sim.scenarios import run_policy
from sea_data.bags import BagError
from sea_data.dataset import load_episode
from sea_lab.graph_compare import (
    STARTUP_ALLOWANCE_S,
    GraphCompareError,
    boundary_entries,
    episode_timeout_s,
    ros_float,
    run_bringup,
)
from sea_sim.plant import PlantParams

GRAPH_METHODS = ("base", "scratch", "residual", "pretrained", "pretrained-residual")


def stand_sim_params(stand: PlantParams, seed: int) -> list[str]:
    """sea_sim's ``NAME:=VALUE`` for the stand: every plant field that differs from config/sim.yaml's."""
    nominal = load_plant()
    params = [f"seed:={seed}"]
    for f in fields(PlantParams):
        value = getattr(stand, f.name)
        if value != getattr(nominal, f.name):
            text = ("true" if value else "false") if isinstance(value, bool) else ros_float(value)
            params.append(f"plant.{f.name}:={text}")
    return params


def graph_argv(method: str, seed: int, trial: Any, run_dir: Path) -> list[str]:
    """The bring-up command of one (method, seed) job; ``trial`` is transfer's ``Trial``."""
    from sea_lab.transfer import pretrained_run

    sim = [a for p in stand_sim_params(trial.stand, seed) for a in ("--sim-param", p)]
    common = ["--free-ports", "--no-console", "--max-restarts-per-hour", "0", *sim]
    episodes = ["--episodes", str(trial.stand_episodes), "--episode-seconds", f"{trial.episode_seconds:g}"]
    if method == "base":
        return [sys.executable, "-m", "sea_bringup", "evaluate", "--agent", "pid", *common, "--gains", "tuned",
                "--trajectory", "training", "--seed", str(seed), *episodes, "--out", str(run_dir)]
    node = [*episodes, "--seed", str(seed), "--checkpoint-every", "1", "--run-dir", str(run_dir)]
    if method in ("residual", "pretrained-residual"):
        node += ["--residual", "tuned-pid"]
    if method in ("pretrained", "pretrained-residual"):
        ft = trial.fine_tune or {}
        node += ["--init-from", str(pretrained_run(trial, method, seed)), "--obs-stats", ft.get("obs_stats", "keep"),
                 "--critic-warmup", str(ft.get("critic_warmup_updates", 1))]
        if ft.get("lr") is not None:
            node += ["--finetune-lr", repr(float(ft["lr"]))]
    return [sys.executable, "-m", "sea_bringup", "train", *common, *node]


def _episode_rows(run_dir: Path) -> list[dict[str, str]]:
    path = run_dir / "episodes.csv"
    if not path.is_file():
        raise GraphCompareError(f"{run_dir}: no episodes.csv: the node ran no episode")
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _number(text: str | None) -> float:
    """A CSV cell as a float; an empty or unreadable one (an aborted episode's) as NaN."""
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _boundary_hits(run_dir: Path, episode: int) -> int:
    bag = run_dir / "bags" / f"episode_{episode:05d}"
    try:
        return boundary_entries(load_episode(bag))
    except BagError as exc:
        raise GraphCompareError(f"{bag}: {exc}") from exc


def _policies_by_episode(run_dir: Path) -> list[tuple[int, Path]]:
    """(episodes its weights learned from, checkpoint) of the run's checkpoints, fewest first: the learner's
    ``episodes_seen``, not the trainer's count, which also holds episodes still queued for the learner."""
    out = []
    for path in ckpt.list_checkpoints(run_dir / "checkpoints"):
        out.append((int(ckpt.load(path).learner["episodes_seen"]), path))
    return sorted(out)


def run_graph_job(method: str, seed: int, trial: Any, folder: Path) -> list[dict[str, Any]]:
    """One (method, seed) through the graph: its rows as transfer's in-process jobs give them.

    Raises:
        GraphCompareError: the bring-up failed or left no usable record (the message names its log).
    """
    from sea_lab.compare import load_policy
    from sea_lab.transfer import EVAL_SEED, evaluate_controller, gains_text, stand_row

    if folder.exists():
        shutil.rmtree(folder)  # this folder is ours: a rerun starts the job afresh
    folder.mkdir(parents=True)
    run_dir = folder / "run"
    log = folder / "bringup.log"
    t0 = time.perf_counter()
    timeout = episode_timeout_s(trial.stand_episodes * trial.episode_seconds) + STARTUP_ALLOWANCE_S
    status = run_bringup(graph_argv(method, seed, trial, run_dir), log, timeout)
    if status != 0:
        raise GraphCompareError(f"{method} seed {seed}: the bring-up exited with {status} (its log: {log})")
    episodes = _episode_rows(run_dir)
    if len(episodes) < trial.stand_episodes:
        raise GraphCompareError(f"{run_dir}: {len(episodes)} episodes, the budget is {trial.stand_episodes} "
                                f"(its log: {log})")
    scored: dict[Path, tuple[float, float]] = {}

    def evaluation(path: Path) -> tuple[float, float]:
        if path not in scored:
            _, policy, cfg = load_policy(str(path), AgentConfig())
            scored[path] = evaluate_controller(trial, lambda traj, secs: run_policy(cfg, policy, traj, EVAL_SEED, secs,
                                                                          plant=trial.stand))
        return scored[path]

    gains = ""
    if method == "base":
        from sea_agent.control.baselines import GAIN_KEYS, load_tuned_gains, pid_controller
        from sea_agent.control.pid import PidController
        from sea_agent.sim.scenarios import run_baseline

        g = load_tuned_gains()
        gains = gains_text({k: getattr(g, k) for k in GAIN_KEYS})
        base_scores = evaluate_controller(trial, lambda traj, secs: run_baseline(
            trial.cfg, pid_controller(PidController(g)), traj, EVAL_SEED, secs, plant=trial.stand))
    else:
        policies = _policies_by_episode(run_dir)
        if not policies:
            raise GraphCompareError(f"{run_dir}: no checkpoint (its log: {log})")
    rows = []
    for k, ep in enumerate(episodes, start=1):
        if method == "base":
            scores = base_scores
        else:
            fit = [p for n, p in policies if n <= k]
            scores = evaluation(fit[-1]) if fit else (math.nan, math.nan)  # no policy of that age was kept
        rows.append(stand_row(method, seed, k, _number(ep.get("mae_n")), _number(ep.get("max_overshoot_pct")),
                         str(ep["end_reason"]).startswith("terminated"), _boundary_hits(run_dir, int(ep["episode"])),
                         scores, gains, t0))
    return rows
