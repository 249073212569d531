"""`ros2 run sea_lab transfer --stand PLANT.yaml --methods ... --stand-episodes N --seeds S --out DIR`.

The stand trial: each method gets the same budget of episodes on a held-out plant (a stand nobody trained or
tuned on, a file in config/sim.yaml's layout), in-process. After every stand episode one row of
``DIR/curves.csv`` holds that episode's own figures (mae_train_n, max_overshoot_pct, estops, boundary_hits)
and the method's deterministic controller scored off the budget on the stand: mae_chirp_n (the 50 N chirp
0.05 -> 0.35 Hz) and mae_sine_0p1hz_n (free in simulation; one more episode each on a real stand).

Methods:

- ``base``: the residual's base controller (config/pid_tuned.yaml's PID, tuned on the nominal simulator),
  unchanged on the stand: the controller a user brings.
- ``tuned-pid``: ``tune-pid``'s search (``sea_lab.tuning``: Optuna TPE, no e-stop, no oscillation at
  Kp x MARGIN_FACTOR) run on the stand, starting from the base's gains. Every episode a trial runs is a
  stand episode (one training sine + the two check sines per trial); a row holds the best gains so far.
- ``scratch``: PPO from scratch (config/agent.yaml, the paper's formulation).
- ``residual``: PPO as a bounded residual on the base (``formulation.residual_base: tuned-pid``,
  ``residual_limit_a`` 0.25 A, initial log-std ``RESIDUAL_INIT_LOG_STD``): the command is base + residual.
- ``pretrained`` / ``pretrained-residual``: the run of the same seed of a pretraining study (``--pretrained
  DIR``, e.g. ``experiment pretrain-stand``: the randomised simulator), variant ``scratch`` / ``residual``,
  fine-tuned on the stand (``sea_agent.ppo.init_from``: ``--finetune-lr``, ``--obs-stats``,
  ``--critic-warmup``). The pretraining's episodes are simulator time, not stand episodes.

Training seed s seeds the network, the sampling, the trajectory draws, the stand's noise and the PID search;
the off-budget evaluations use plant seed ``EVAL_SEED`` for every method. ``DIR/summary.md`` gives, per
method and seed, the first stand episode whose chirp MAE is below the stand-tuned PID's (its best gains at
the end of the budget, same seed), the final MAEs with their 95 % t interval over seeds, and the worst
overshoot of the first 5 stand episodes. The output ends with one line per learning method:
``transfer: <method> beats tuned-pid after <median> stand episodes (<k>/<S> seeds)``.

An existing DIR/curves.csv is resumed: (method, seed) jobs with all their rows are kept, the others rerun.
"""

from __future__ import annotations

import argparse
import csv
import math
import shlex
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from sea_agent.config import RESIDUAL_INIT_LOG_STD, AgentConfig, load_agent_config
from sea_agent.control.baselines import GAIN_KEYS, BaselineError, load_tuned_gains, pid_controller, pid_factory
from sea_agent.control.pid import PidController
from sea_agent.ppo.policy import configure_torch_threads
from sea_agent.sim.env import EnvConfig
from sea_agent.sim.scenarios import Outcome, mean_ci95, run_baseline
from sea_lab.graph_compare import GraphCompareError
from sea_lab.transfer_graph import GRAPH_METHODS, run_graph_job
from sea_sim.plant import PlantError, PlantParams, load_plant_params
from sea_task.trajectory import SineTrajectory, chirp_for

METHODS = ("base", "tuned-pid", "scratch", "residual", "pretrained", "pretrained-residual")
LEARNERS = ("scratch", "residual", "pretrained", "pretrained-residual")
# The pretraining study's variant each pretrained method fine-tunes (config/experiments/pretrain-stand.yaml).
PRETRAINED_VARIANT = {"pretrained": "scratch", "pretrained-residual": "residual"}
EVAL_SEED = 777_000  # compare's first evaluation plant seed: never a training seed here
GENTLE_EPISODES = 5  # the "gentle start" figure: worst overshoot over these first stand episodes
FIELDS = ("method", "seed", "stand_episode", "mae_train_n", "max_overshoot_pct", "estops", "boundary_hits",
          "mae_chirp_n", "mae_sine_0p1hz_n", "gains", "wall_s")


class TransferError(ValueError):
    """A bad option or stand file; the message names it."""


@dataclass(frozen=True)
class Trial:
    """What every job of one transfer run shares (picklable: jobs run in worker processes)."""

    stand: PlantParams
    cfg: AgentConfig
    stand_episodes: int
    episode_seconds: float
    eval_seconds: float
    pretrained: Path | None = None  # the pretraining study's folder (DIR/<variant>-s<seed>/)
    fine_tune: dict[str, Any] | None = None  # FineTune's options but run_dir


def method_config(method: str, cfg: AgentConfig, seed: int) -> AgentConfig:
    """The agent config a learning method trains with, for training seed ``seed``."""
    if method == "scratch":
        return cfg.replace(formulation={"seed": seed})
    if method == "residual":
        return cfg.replace(formulation={"seed": seed, "residual_base": "tuned-pid"},
                           ppo={"init_log_std": RESIDUAL_INIT_LOG_STD})
    raise TransferError(f"{method!r} is not a learning method ({', '.join(LEARNERS)})")


def evaluate_controller(trial: Trial, score: Callable[[Any, float], Outcome]) -> tuple[float, float]:
    """(chirp MAE, 0.1 Hz sine MAE) [N] of one deterministic controller on the stand, off the budget."""
    f = trial.cfg.formulation
    chirp = score(chirp_for(f, trial.eval_seconds), trial.eval_seconds)
    sine = score(SineTrajectory(0.1, f.force_amplitude_n), trial.eval_seconds)
    return chirp.mae_n, sine.mae_n


def stand_row(method: str, seed: int, episode: int, mae_train_n: float, overshoot_pct: float, estop: bool,
         boundary_hits: int, evaluated: tuple[float, float], gains: str, t0: float) -> dict[str, Any]:
    return {"method": method, "seed": seed, "stand_episode": episode, "mae_train_n": mae_train_n,
            "max_overshoot_pct": overshoot_pct, "estops": int(estop), "boundary_hits": int(boundary_hits),
            "mae_chirp_n": evaluated[0], "mae_sine_0p1hz_n": evaluated[1], "gains": gains,
            "wall_s": time.perf_counter() - t0}


def pretrained_run(trial: Trial, method: str, seed: int) -> Path:
    """The pretraining run a pretrained method of training seed ``seed`` fine-tunes."""
    assert trial.pretrained is not None
    return trial.pretrained / f"{PRETRAINED_VARIANT[method]}-s{seed}"


def run_learners(method: str, seeds: Sequence[int], trial: Trial) -> list[dict[str, Any]]:
    """PPO (scratch, residual, or either fine-tuned from its pretraining) for the stand budget, its seeds
    stacked (``StackedRuns``: each seed's run as it would be alone): one row per seed and stand episode."""
    from sea_agent.ppo.init_from import FineTune, fine_tune_config, init_learner, read_run
    from sea_agent.sim.stacked import StackedRuns

    cfgs, starts = [], []
    for seed in seeds:
        episode_cfg = trial.cfg.replace(formulation={"seed": seed, "episode_seconds": trial.episode_seconds})
        if method in PRETRAINED_VARIANT:
            ft = FineTune(pretrained_run(trial, method, seed), **(trial.fine_tune or {}))
            pre = read_run(ft.run_dir)
            cfgs.append(fine_tune_config(episode_cfg, pre, ft))
            starts.append((pre, ft))
        else:
            cfgs.append(method_config(method, trial.cfg, seed).replace(
                formulation={"episode_seconds": trial.episode_seconds}))
            starts.append(None)
    runs = StackedRuns(cfgs, EnvConfig(plant=trial.stand))  # element k: the stand with seed k's noise
    for k, start in enumerate(starts):
        if start is not None:
            init_learner(runs.learners[k], *start)
            runs.policy.load(k, runs.learners[k].policy_weights())
    rows = []
    t0 = time.perf_counter()
    for episode in range(1, trial.stand_episodes + 1):
        records = runs.train_round()
        chirp, sine = evaluate_stack(runs.policy, cfgs[0], trial)
        for k, (seed, rec) in enumerate(zip(seeds, records, strict=True)):
            rows.append(stand_row(method, seed, episode, rec.metrics.mae_n, rec.metrics.max_overshoot_pct,
                             rec.terminated, rec.boundary_hits, (chirp[k], sine[k]), "", t0))
        if episode % 5 == 0 or episode == trial.stand_episodes:  # an overnight log shows where it is
            print(f"transfer: {method}: stand episode {episode}/{trial.stand_episodes}, chirp MAE "
                  f"{np.mean(chirp):.2f} N (mean of {len(seeds)} seeds) | {time.perf_counter() - t0:.0f} s", flush=True)
    return rows


def evaluate_stack(policy: Any, cfg: AgentConfig, trial: Trial) -> tuple[list[float], list[float]]:
    """(chirp MAE, 0.1 Hz sine MAE) [N] of each of a stack's K deterministic policies on the stand, off the
    budget: every element is the evaluation plant of ``run_policy`` (plant seed EVAL_SEED, its stream 0)."""
    from sea_agent.sim.env import SeaEnvCore
    from sea_task.reward import accumulated_metrics

    f = cfg.formulation
    k = policy.k
    ecfg = cfg.replace(formulation={"episode_seconds": trial.eval_seconds})
    out = []
    for traj in (chirp_for(f, trial.eval_seconds), SineTrajectory(0.1, f.force_amplitude_n)):
        core = SeaEnvCore(ecfg, EnvConfig(batch_size=k, plant=trial.stand, seed=EVAL_SEED), traj)
        for b in range(k):
            core.plant.seed_element(b, EVAL_SEED, 0)
        core.plant.reset()
        obs = core.reset()
        desired, force = [], []
        live = np.ones(k, bool)
        steps = np.zeros(k, np.int64)
        while live.any():
            s = core.step(np.where(live, policy.mean(obs), 0.0))
            desired.append(s.desired_force_n.copy())
            force.append(s.force_n.copy())
            steps += live
            live &= ~(s.terminated | s.truncated)
            obs = s.obs
        d, m = np.array(desired), np.array(force)
        out.append([accumulated_metrics(d[: steps[b], b], m[: steps[b], b], f.force_amplitude_n,
                                        f.reward_divisor).mae_n for b in range(k)])
    return out[0], out[1]


def gains_text(params: dict[str, float]) -> str:
    return " ".join(f"{k}={params[k]:.4g}" for k in GAIN_KEYS if k in params)


def run_base(seed: int, trial: Trial) -> list[dict[str, Any]]:
    """The base controller on the stand's training draws, unchanged: one row per stand episode."""
    from sea_task.trajectory import training_trajectory

    gains = load_tuned_gains()
    form = trial.cfg.replace(formulation={"seed": seed, "episode_seconds": trial.episode_seconds}).formulation

    def score(traj, seconds):
        return run_baseline(trial.cfg, pid_controller(PidController(gains)), traj, EVAL_SEED, seconds,
                            plant=trial.stand)

    evaluated = evaluate_controller(trial, score)
    text = gains_text({k: getattr(gains, k) for k in GAIN_KEYS})
    rows = []
    t0 = time.perf_counter()
    for episode in range(1, trial.stand_episodes + 1):
        traj, _ = training_trajectory(form, episode - 1)
        o = run_baseline(trial.cfg, pid_controller(PidController(gains)), traj, seed, trial.episode_seconds,
                         plant=trial.stand)
        rows.append(stand_row("base", seed, episode, o.mae_n, o.max_overshoot_pct, o.estop, o.boundary_hits,
                         evaluated, text, t0))
    return rows


class _BudgetSpentError(Exception):
    """The PID search has used every stand episode."""


def run_tuned_pid(seed: int, trial: Trial) -> list[dict[str, Any]]:
    """tune-pid's search on the stand within the episode budget; each row holds the best gains so far."""
    from sea_lab.tune_pid import PID_SPACE
    from sea_lab.tuning import BaselineObjective, GainSearch, Verdict

    cfg = trial.cfg
    base = load_tuned_gains()
    make = pid_factory(base)
    rows: list[dict[str, Any]] = []
    best: dict[str, Any] = {"params": {k: getattr(base, k) for k in GAIN_KEYS}, "cost": math.inf}
    scored: dict[str, tuple[float, float]] = {}
    t0 = time.perf_counter()

    def best_scores() -> tuple[float, float]:
        key = gains_text(best["params"])
        if key not in scored:
            def score(traj, seconds):
                return run_baseline(cfg, make(best["params"]), traj, EVAL_SEED, seconds, plant=trial.stand)
            scored[key] = evaluate_controller(trial, score)
        return scored[key]

    class Objective(BaselineObjective):
        def episode(self, params, kp_factor, trajectory, plant_seed):
            if len(rows) >= trial.stand_episodes:
                raise _BudgetSpentError
            o = super().episode(params, kp_factor, trajectory, plant_seed)
            rows.append(stand_row("tuned-pid", seed, len(rows) + 1, o.mae_n, o.max_overshoot_pct, o.estop,
                             o.boundary_hits, best_scores(), gains_text(best["params"]), t0))
            return o

        def __call__(self, params):
            try:
                return super().__call__(params)
            except _BudgetSpentError:  # the trial the budget cut short is not scored
                return Verdict(cost=math.inf, oscillating=True, detail={"reason": "stand budget spent"})

    objective = Objective(cfg, make, [seed], n_frequencies=1, seconds=trial.episode_seconds, plant=trial.stand)

    def on_trial(rec) -> None:
        if rec.verdict.feasible and rec.verdict.cost < best["cost"]:
            best.update(params=dict(rec.params), cost=rec.verdict.cost)

    start = {k: getattr(base, k) for k in GAIN_KEYS}
    search = GainSearch(PID_SPACE, objective, n_trials=trial.stand_episodes, seed=seed, enqueue=[start],
                        on_trial=on_trial, stop=lambda: len(rows) >= trial.stand_episodes)
    search.run()
    # Rows written before the last trial finished show the best gains as they were then; the last row
    # (the budget's end) gets the final best, which the summary compares against.
    if rows:
        rows[-1]["mae_chirp_n"], rows[-1]["mae_sine_0p1hz_n"] = best_scores()
        rows[-1]["gains"] = gains_text(best["params"])
    return rows


def run_job(method: str, seeds: Sequence[int], trial: Trial) -> list[dict[str, Any]]:
    """One method's rows: a learning method's seeds stacked in one job, a fixed controller's one by one."""
    configure_torch_threads(1)
    if method in LEARNERS:
        return run_learners(method, seeds, trial)
    run = run_base if method == "base" else run_tuned_pid
    return [row for seed in seeds for row in run(seed, trial)]


# ---- summary -------------------------------------------------------------------------------------


def _final(rows: Sequence[dict[str, Any]], method: str, seed: int) -> dict[str, Any] | None:
    mine = [r for r in rows if r["method"] == method and int(r["seed"]) == seed]
    return max(mine, key=lambda r: int(r["stand_episode"])) if mine else None


def summarise(rows: Sequence[dict[str, Any]], methods: Sequence[str], seeds: Sequence[int],
              reference: tuple[str, float, float] | None = None) -> tuple[str, list[str]]:
    """summary.md's text and the final output lines (see the module docstring). ``reference``: (file,
    chirp MAE, 0.1 Hz MAE) of a PID tuned on the stand off the budget (``--reference-pid``)."""
    ref = "tuned-pid" if "tuned-pid" in methods else ("base" if "base" in methods else None)
    against = "the stand-tuned PID" if ref == "tuned-pid" else "the base"
    lines = [f"| method | seed | first episode below {against} (chirp) | final chirp MAE [N] | "
             "final 0.1 Hz MAE [N] | worst overshoot, first 5 episodes [%] | e-stops |",
             "|---|---|---|---|---|---|---|"]
    out_lines = []
    finals: dict[str, dict[str, list[float]]] = {}
    beats: dict[str, list[int | None]] = {}
    for method in methods:
        for seed in seeds:
            mine = sorted((r for r in rows if r["method"] == method and int(r["seed"]) == seed),
                          key=lambda r: int(r["stand_episode"]))
            if not mine:
                continue
            target = _final(rows, ref, seed) if ref else None
            first = None
            if target is not None and method != ref:
                first = next((int(r["stand_episode"]) for r in mine
                              if float(r["mae_chirp_n"]) < float(target["mae_chirp_n"])), None)
                beats.setdefault(method, []).append(first)
            last = mine[-1]
            gentle = max(float(r["max_overshoot_pct"]) for r in mine[:GENTLE_EPISODES])
            estops = sum(int(r["estops"]) for r in mine)
            f = finals.setdefault(method, {"chirp": [], "sine": [], "gentle": []})
            f["chirp"].append(float(last["mae_chirp_n"]))
            f["sine"].append(float(last["mae_sine_0p1hz_n"]))
            f["gentle"].append(gentle)
            beat = "reference" if method == ref else ("not within the budget" if first is None else str(first))
            lines.append(f"| {method} | {seed} | {beat} | {float(last['mae_chirp_n']):.2f} | "
                         f"{float(last['mae_sine_0p1hz_n']):.2f} | {gentle:.0f} | {estops} |")
    lines += ["", "Final MAE over training seeds (mean ± 95 % t interval):", "",
              "| method | seeds | chirp MAE [N] | 0.1 Hz MAE [N] | worst overshoot, first 5 episodes [%] |",
              "|---|---|---|---|---|"]
    for method, f in finals.items():
        parts = []
        for key in ("chirp", "sine", "gentle"):
            m, ci = mean_ci95(f[key])
            parts.append(f"{m:.2f}" + (f" ± {ci:.2f}" if math.isfinite(ci) else ""))
        lines.append(f"| {method} | {len(f['chirp'])} | " + " | ".join(parts) + " |")
    if reference is not None:
        name, chirp, sine = reference
        lines += ["", f"Reference: a PID tuned on this stand off the budget ({name}, `tune-pid --plant`): chirp "
                  f"{chirp:.2f} N, 0.1 Hz {sine:.2f} N. Final chirp MAE against it (mean over seeds):", ""]
        for method, f in finals.items():
            m = float(np.mean(f["chirp"]))
            lines.append(f"- {method}: {100 * (m - chirp) / chirp:+.0f} %")
    lines += _against_best_pid(rows, methods, seeds, reference)
    for method, found in beats.items():
        hits = [x for x in found if x is not None]
        median = f"{statistics.median(hits):g}" if hits else "-"
        out_lines.append(f"transfer: {method} beats {ref} after {median} stand episodes "
                         f"({len(hits)}/{len(found)} seeds)")
    return "\n".join(lines) + "\n", out_lines


BEAT_BY = 0.30  # the stand trial's goal: a chirp MAE this fraction below the best PID on the stand


def _against_best_pid(rows: Sequence[dict[str, Any]], methods: Sequence[str], seeds: Sequence[int],
                      reference: tuple[str, float, float] | None) -> list[str]:
    """summary.md's lines on each learner's final chirp MAE against the best PID a user has on the stand: per
    seed the lowest final chirp MAE of the base, that seed's tuned-pid and the off-budget reference (a tuning
    that comes out worse than the PID it started from is not what a user would keep)."""
    pids = [m for m in ("base", "tuned-pid") if m in methods]
    if not pids and reference is None:
        return []
    best: dict[int, float] = {}
    for seed in seeds:
        candidates = [float(r["mae_chirp_n"]) for m in pids if (r := _final(rows, m, seed)) is not None]
        candidates += [reference[1]] if reference is not None else []
        if candidates:
            best[seed] = min(candidates)
    names = [*pids, *(["the reference"] if reference is not None else [])]
    out = ["", f"Final chirp MAE against the best PID on this stand (per seed the lowest of {', '.join(names)}: "
           + ", ".join(f"{best[s]:.2f} N" for s in seeds if s in best) + "), per seed:", ""]
    for method in methods:
        if method in ("base", "tuned-pid"):
            continue
        diffs = [100 * (float(r["mae_chirp_n"]) - best[s]) / best[s] for s in seeds
                 if s in best and (r := _final(rows, method, s)) is not None]
        if diffs:
            hits = sum(d <= -100 * BEAT_BY for d in diffs)
            out.append(f"- {method}: " + ", ".join(f"{d:+.0f} %" for d in diffs)
                       + f" ({hits}/{len(diffs)} seeds {100 * BEAT_BY:.0f} % or more below)")
    return out


def plot_curves(rows: Sequence[dict[str, Any]], methods: Sequence[str], path: Path, title: str,
                episode_seconds: float, reference: tuple[str, float, float] | None = None) -> Path:
    """DIR/curves.png: chirp and 0.1 Hz MAE after each stand episode, per method the mean over seeds with
    its 95 % t band (one seed: its curve); ``reference`` (``--reference-pid``) as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    panels = ((axes[0], "mae_chirp_n", "chirp 0.05-0.35 Hz"), (axes[1], "mae_sine_0p1hz_n", "sine 0.1 Hz"))
    for ax, key, label in panels:
        for method in methods:
            mine = [r for r in rows if r["method"] == method]
            episodes = sorted({int(r["stand_episode"]) for r in mine})
            if not episodes:
                continue
            stats = [mean_ci95([float(r[key]) for r in mine if int(r["stand_episode"]) == e]) for e in episodes]
            mean = np.array([m for m, _ in stats])
            half = np.array([0.0 if not math.isfinite(c) else c for _, c in stats])
            (line,) = ax.plot(episodes, mean, label=method, linestyle=":" if method == "base" else "-",
                              linewidth=2.5 if method == "base" else 1.5, zorder=3 if method == "base" else 2)
            ax.fill_between(episodes, mean - half, mean + half, color=line.get_color(), alpha=0.2)
        if reference is not None:
            value = reference[1] if key == "mae_chirp_n" else reference[2]
            ax.axhline(value, color="black", linestyle="--", linewidth=1, label="PID tuned off the budget")
        ax.set_title(f"deterministic MAE on the stand, {label}")
        ax.set_xlabel(f"stand episode ({episode_seconds:g} s each)")
        ax.set_ylabel("MAE [N]")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---- command line --------------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ros2 run sea_lab transfer", description=__doc__.splitlines()[0])
    p.add_argument("--stand", type=Path, required=True, help="held-out plant: a file in config/sim.yaml's layout")
    p.add_argument("--methods", default="base,tuned-pid,scratch,residual",
                   help=f"comma-separated, of {', '.join(METHODS)}")
    p.add_argument("--stand-episodes", type=int, default=30, help="episodes on the stand per method and seed")
    p.add_argument("--seeds", type=int, default=4, help="training seeds 1..S")
    p.add_argument("--out", type=Path, required=True, help="output folder (curves.csv, summary.md)")
    p.add_argument("--episode-seconds", type=float, default=60.0, help="length of a stand episode [s]")
    p.add_argument("--eval-seconds", type=float, default=60.0, help="length of the off-budget evaluations [s]")
    p.add_argument("--workers", type=int, default=1, help="jobs (method x seed) run in parallel processes")
    p.add_argument("--pretrained", type=Path, help="pretraining study folder (experiment pretrain-stand): "
                   "pretrained fine-tunes its scratch-s<seed>, pretrained-residual its residual-s<seed>")
    p.add_argument("--finetune-lr", type=float, help="constant learning rate of the fine-tuning "
                   "(default: the pretrained run's own schedule from episode 0)")
    p.add_argument("--obs-stats", choices=("keep", "restart"), default="keep",
                   help="observation statistics of the pretraining: keep, or restart them on the stand")
    p.add_argument("--critic-warmup", type=int, default=1, help="first updates on the stand that train only the "
                   "critic (default 1)")
    p.add_argument("--reference-pid", type=Path, help="a PID tuned on this stand off the budget (tune-pid --plant "
                   "--out FILE): its MAE goes into summary.md as a reference")
    p.add_argument("--through-graph", action="store_true", help="run the stand episodes of base and the learning "
                   "methods through the node graph, one bring-up per method and seed (tuned-pid's search stays "
                   "in-process); DIR/graph/<method>/seed-<S>/ keeps each run")
    return p


def check(opts: argparse.Namespace) -> tuple[list[str], PlantParams]:
    methods = [m.strip() for m in opts.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if not methods or unknown:
        raise TransferError(f"--methods: unknown {', '.join(unknown) or '(none given)'}; use {', '.join(METHODS)}")
    if len(set(methods)) != len(methods):
        raise TransferError("--methods: a method is named twice")
    if opts.stand_episodes < 1 or opts.seeds < 1 or opts.workers < 1:
        raise TransferError("--stand-episodes, --seeds and --workers must be >= 1")
    for name in ("episode_seconds", "eval_seconds"):
        value = getattr(opts, name)
        if not (math.isfinite(value) and 0.5 <= value <= 3600):
            raise TransferError(f"--{name.replace('_', '-')}: must be within 0.5-3600 s, got {value}")
    wants = [m for m in methods if m in PRETRAINED_VARIANT]
    if wants and opts.pretrained is None:
        raise TransferError(f"--methods {', '.join(wants)}: needs --pretrained STUDY_DIR (experiment pretrain-stand)")
    if wants:
        from sea_agent.ppo.init_from import FineTune, FineTuneError

        try:
            FineTune(opts.pretrained, opts.finetune_lr, opts.obs_stats, opts.critic_warmup)
        except FineTuneError as exc:
            raise TransferError(f"fine-tuning option {exc}") from exc
        missing = [str(opts.pretrained / f"{PRETRAINED_VARIANT[m]}-s{s}") for m in wants
                   for s in range(1, opts.seeds + 1)
                   if not (opts.pretrained / f"{PRETRAINED_VARIANT[m]}-s{s}" / "checkpoints" / "state.pt").is_file()]
        if missing:
            raise TransferError(f"--pretrained: no checkpoint in {', '.join(missing)}")
    if not opts.stand.is_file():
        raise TransferError(f"--stand: no such file {opts.stand}")
    if opts.reference_pid is not None:
        try:
            load_tuned_gains(opts.reference_pid)
        except BaselineError as exc:
            raise TransferError(f"--reference-pid: {exc}") from exc
    try:
        stand = load_plant_params(opts.stand)
    except (PlantError, ValueError, TypeError) as exc:
        raise TransferError(f"--stand {opts.stand}: {exc}") from exc
    return methods, stand


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the parent, which gives up the running jobs and keeps the finished ones."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _file_digest(path: Path | None) -> str | None:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path is not None and path.is_file() else None


def trial_record(opts: argparse.Namespace, methods: Sequence[str]) -> dict[str, Any]:
    """What decides the rows of DIR/curves.csv besides method and seed: a resume must agree on all of it
    (the pretraining and fine-tuning options once a pretrained method has run)."""
    from sea_common.packages import config_file

    record = {"stand": str(opts.stand), "stand_sha256": _file_digest(opts.stand),
              "base_gains_sha256": _file_digest(config_file("pid_tuned.yaml")),
              "stand_episodes": opts.stand_episodes, "episode_seconds": opts.episode_seconds,
              "eval_seconds": opts.eval_seconds, "through_graph": bool(opts.through_graph)}
    if "residual" in methods:
        record["residual_init_log_std"] = RESIDUAL_INIT_LOG_STD
    if any(m in PRETRAINED_VARIANT for m in methods):
        record.update(pretrained=str(opts.pretrained), finetune_lr=opts.finetune_lr, obs_stats=opts.obs_stats,
                      critic_warmup=opts.critic_warmup)
    return record


def check_trial_record(path: Path, record: dict[str, Any]) -> None:
    """Write DIR/trial.yaml, or check a resumed one against this command (TransferError naming what
    differs); options a resume adds (pretrained methods to an earlier trial) are added to it."""
    import yaml

    old = (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}
    differs = [k for k in record if k in old and old[k] != record[k]]
    if differs:
        k = differs[0]
        raise TransferError(f"{path.parent} holds a trial with {k} {old[k]!r}, this command's is "
                            f"{record[k]!r}: give another --out, or the same options")
    if any(k not in old for k in record):
        path.write_text(yaml.safe_dump({**old, **record}, sort_keys=False))


def _read_rows(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write_rows(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    tmp.replace(path)  # a crash mid-write leaves the previous file whole


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    opts = parser().parse_args(argv)
    try:
        methods, stand = check(opts)
        cfg = load_agent_config()
        if {"base", "tuned-pid", "residual", "pretrained-residual"} & set(methods):
            load_tuned_gains()  # the base of these methods: a missing or broken file is named now
    except (TransferError, BaselineError) as exc:
        print(f"transfer: error: {exc}", file=sys.stderr)
        return 2
    fine_tune = {"lr": opts.finetune_lr, "obs_stats": opts.obs_stats, "critic_warmup_updates": opts.critic_warmup}
    trial = Trial(stand, cfg, opts.stand_episodes, opts.episode_seconds, opts.eval_seconds, opts.pretrained, fine_tune)
    seeds = list(range(1, opts.seeds + 1))
    opts.out.mkdir(parents=True, exist_ok=True)
    try:
        check_trial_record(opts.out / "trial.yaml", trial_record(opts, methods))
    except TransferError as exc:
        print(f"transfer: error: {exc}", file=sys.stderr)
        return 2
    curves = opts.out / "curves.csv"
    rows = _read_rows(curves)
    # Complete: every stand episode of the budget (through the graph, aborted episodes add rows).
    done = {(m, s) for m in methods for s in seeds
            if sum(1 for r in rows if r["method"] == m and int(r["seed"]) == s) >= opts.stand_episodes}
    # Rows of methods this command does not run stay; an unfinished job's rows go (it reruns).
    rows = [r for r in rows if (r["method"], int(r["seed"])) in done or r["method"] not in methods]
    # A learning method's missing seeds are one stacked job; a fixed controller's, one job per seed.
    jobs: list[tuple[str, tuple[int, ...]]] = []
    graph_jobs: list[tuple[str, int]] = []
    for m in methods:
        missing = tuple(s for s in seeds if (m, s) not in done)
        if not missing:
            continue
        if opts.through_graph and m in GRAPH_METHODS:
            graph_jobs += [(m, s) for s in missing]
        else:
            jobs += [(m, missing)] if m in LEARNERS else [(m, (s,)) for s in missing]
    t0 = time.perf_counter()
    print(f"transfer: {len(jobs) + len(graph_jobs)} jobs ({len(done)} method-seeds already in {curves}"
          f"{f'; {len(graph_jobs)} through the graph' if graph_jobs else ''}), {opts.stand_episodes} stand episodes "
          f"of {opts.episode_seconds:g} s each, {opts.workers} worker(s)", flush=True)
    failed: list[str] = []

    def done_job(m: str, job_seeds: Sequence[int], new: list[dict[str, Any]]) -> None:
        rows.extend(new)
        _write_rows(curves, rows)  # after every job: a kill loses only the jobs still running
        for s in job_seeds:
            mine = [r for r in new if r["seed"] == s]
            last = mine[-1]
            print(f"transfer: {m} seed {s}: chirp {last['mae_chirp_n']:.2f} N, "
                  f"0.1 Hz {last['mae_sine_0p1hz_n']:.2f} N after {len(mine)} stand episodes, "
                  f"e-stops {sum(r['estops'] for r in mine)} | {time.perf_counter() - t0:.0f} s", flush=True)

    def job_failed(m: str, job_seeds: Sequence[int], exc: Exception) -> None:
        failed.append(m)  # one job's failure (a diverged run, a bad pretrained run, a bring-up) is its own
        print(f"transfer: error: {m} seeds {', '.join(map(str, job_seeds))}: {type(exc).__name__}: {exc} "
              "(its rows are not written; the other jobs go on)", file=sys.stderr, flush=True)

    pool = ProcessPoolExecutor(opts.workers, mp_context=get_context("spawn"), initializer=_ignore_sigint)
    try:
        futures = {pool.submit(run_job, m, job_seeds, trial): (m, job_seeds) for m, job_seeds in jobs}
        for m, s in graph_jobs:  # one bring-up at a time, beside the in-process jobs
            try:
                new = run_graph_job(m, s, trial, opts.out / "graph" / m / f"seed-{s}")
            except GraphCompareError as exc:
                job_failed(m, (s,), exc)
                continue
            done_job(m, (s,), new)
        for fut in as_completed(futures):
            m, job_seeds = futures[fut]
            try:
                new = fut.result()
            except Exception as exc:
                job_failed(m, job_seeds, exc)
                continue
            done_job(m, job_seeds, new)
    except KeyboardInterrupt:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list(getattr(pool, "_processes", {}).values()):  # the jobs running now are given up
            proc.terminate()
        print(f"transfer: interrupted; finished jobs are in {curves} (rerun the command to resume)", file=sys.stderr)
        return 130
    pool.shutdown()
    reference = None
    if opts.reference_pid is not None:
        gains = load_tuned_gains(opts.reference_pid)

        def score(traj, seconds):
            return run_baseline(cfg, pid_controller(PidController(gains)), traj, EVAL_SEED, seconds, plant=stand)

        reference = (opts.reference_pid.name, *evaluate_controller(trial, score))
    text, lines = summarise(rows, methods, seeds, reference)
    command = "ros2 run sea_lab transfer " + " ".join(shlex.quote(a) for a in argv)
    (opts.out / "summary.md").write_text(f"Written by `{command}`.\n\n{text}")
    plot_curves(rows, methods, opts.out / "curves.png",
                f"stand {opts.stand.stem}: {opts.seeds} training seeds, mean and 95 % t band", opts.episode_seconds,
                reference)
    for line in lines:
        print(line)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
