"""`ros2 run sea_lab experiment STUDY`: a study's runs (variants x seeds) stacked in-process, on W workers.

Usage::

    experiment STUDY [--seeds N] [--episodes N] [--episode-seconds S] [--workers W] [--out DIR]
    experiment --resume DIR [--episodes N] [--workers W] [--reuse STUDY_DIR...]
    experiment STUDY|--resume DIR ... --ray [ADDRESS]    # the stacks of runs as Ray tasks (experiment_ray.py)

STUDY is a name in config/experiments/ (or a path to a study YAML; see ``study.py``). DIR (default
runs/experiments/<study>-<date-time>) gets ``study.yaml`` (the resolved study), one folder per run
(``config.yaml``, ``episodes.csv`` and ``updates.csv`` with the trainer's columns, ``checkpoints/state.pt``,
``eval.json``), ``summary.csv`` and ``plots/``. Each worker is one process (one torch thread) that
trains its share of the runs as ``stacked.StackedRuns`` (runs that cannot share a stack take turns).
A progress line every ``progress_every`` episodes per run, with an ETA. Ctrl-C (or SIGTERM): every
worker finishes its round, checkpoints every run and stops; ``--resume DIR`` continues exactly
(rows past a run's checkpoint are dropped first). Runs that would train exactly alike over the
study's length (``study.identical_runs``: paper-lr's constant and lr_beta before episode 500) are
trained once; the other gets a copy and says so in its config.yaml (``trained_as``). ``--reuse
STUDY_DIR...`` does the same across studies: a run of another study folder that trains exactly as one
of this study's (obs-filter's running_filter and paper-lr's lr_alpha) is copied, then trained on if it
is shorter (``copied_from``). ``--ray [ADDRESS]``: the same shares, each of their stacks a Ray task
on a local Ray instance (no ADDRESS) or a cluster whose nodes share the study folder's filesystem;
``experiment_ray`` says how. Bad input: one line on stderr, exit 2, nothing written.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import queue
import re
import signal
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn

import yaml

from sea_agent.run_dir import append_csv_row
from sea_common.cli import strip_ros_args as _strip_ros_args
from sea_common.eta import format_duration
from sea_lab.study import (
    RunSpec,
    Study,
    StudyError,
    find_study,
    identical_runs,
    load_run_policy,
    load_study,
    run_key,
    study_from_record,
    study_record,
)

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
EPISODE_COLUMNS = ("episode", "used_for_learning", "end_reason", "trajectory", "frequency_hz", "seed",
                   "policy_version", "steps", "episode_reward", "mae_n", "max_overshoot_pct", "safety_events",
                   "overridden_steps", "wall_time_s", "sim_time_s", "speed_x_realtime")
EVAL_SEED = 12345  # plant seed of the final evaluation episodes (the same for every run)
# --ray's value: "local" (no value), "auto" (RAY_ADDRESS or the cluster on this node), or a head node.
_RAY_ADDRESS = re.compile(r"^(local|auto|(ray://)?[A-Za-z0-9_.-]+:[0-9]{1,5})$")


# ---- one run's folder ------------------------------------------------------------------------------
def _episode_row(rec: Any, dt_s: float) -> dict[str, Any]:
    m = rec.metrics
    sim_s = m.steps * dt_s
    return {"episode": rec.episode, "used_for_learning": True,
            "end_reason": "terminated" if rec.terminated else "truncated", "trajectory": rec.trajectory,
            "frequency_hz": rec.frequency_hz, "seed": rec.seed, "policy_version": rec.policy_version,
            "steps": m.steps, "episode_reward": m.reward_sum, "mae_n": m.mae_n,
            "max_overshoot_pct": m.max_overshoot_pct, "safety_events": int(rec.terminated),
            "overridden_steps": rec.overridden_steps, "wall_time_s": rec.wall_time_s, "sim_time_s": sim_s,
            "speed_x_realtime": sim_s / rec.wall_time_s if rec.wall_time_s > 0 else float("nan")}


def _truncate(path: Path, episodes: int) -> None:
    """Keep the rows of episodes < ``episodes`` (a resume drops what came after its checkpoint)."""
    if not path.is_file():
        return
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames or []
        rows = [r for r in reader if int(r["episode"]) < episodes]
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _save(path: Path, state: dict[str, Any]) -> None:
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _evaluate(spec: RunSpec, weights: Any) -> dict[str, float]:
    """Deterministic episodes of the final policy: the 0.1 Hz sine and the chirp (paper Fig. 5)."""
    from sea_agent.ppo.policy import FastPolicy
    from sea_agent.sim.env import EnvConfig, SeaEnvCore
    from sea_agent.sim.inprocess import run_episode
    from sea_task.trajectory import ChirpTrajectory, SineTrajectory

    f = spec.cfg.formulation
    out = {}
    for key, traj in (("mae_sine_0p1hz_n", SineTrajectory(0.1, f.force_amplitude_n)),
                      ("mae_chirp_n", ChirpTrajectory(f.chirp_start_hz, f.chirp_end_hz, f.episode_seconds,
                                                      f.force_amplitude_n))):
        core = SeaEnvCore(spec.cfg, EnvConfig(seed=EVAL_SEED), traj)
        rec = run_episode(core, FastPolicy(spec.cfg, weights, seed=EVAL_SEED), None, deterministic=True)
        out[key] = rec.metrics.mae_n
        out[key.replace("mae_", "reward_").removesuffix("_n")] = rec.metrics.reward_sum
    return out


# ---- the worker process --------------------------------------------------------------------------
def _groups(specs: list[RunSpec], done: dict[str, int]) -> list[list[RunSpec]]:
    """Runs split into stacks of runs that can share one (first fit): stackable configs and the same
    number of episodes done (a stack counts its rounds once for all its runs)."""
    from sea_agent.sim.stacked import check_stackable

    groups: list[list[RunSpec]] = []
    for spec in specs:
        for g in groups:
            if done[g[0].name] == done[spec.name] and check_stackable([g[0].cfg, spec.cfg]) is None:
                g.append(spec)
                break
        else:
            groups.append([spec])
    return groups


def _worker_main(folder: str, episodes: int | None, names: list[str], messages: Any, stop: Any) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent turns Ctrl-C into ``stop``
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from sea_agent.ppo.policy import configure_torch_threads

    configure_torch_threads(1)
    try:
        results = _work(Path(folder), episodes, names, messages, stop)
        messages.put(("stopped", os.getpid(), names) if results is None else ("done", os.getpid(), results))
    except BaseException as exc:  # reported to the parent, which exits non-zero
        import traceback

        messages.put(("error", os.getpid(), f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


def _work(folder: Path, episodes: int | None, names: list[str], messages: Any,
          stop: Any) -> list[dict[str, Any]] | None:
    """Trains runs ``names`` of the study in ``folder`` round by round, each from its checkpoint, until
    done (their evaluations, see ``_finish_stacks``) or ``stop.is_set()`` (None, every run checkpointed);
    ``messages.put(("round", pid, report))`` after every round. What a local worker runs for its share
    and a Ray task for its stack (``experiment_ray``)."""
    study = study_from_record(folder, episodes)
    specs = [s for s in study.runs() if s.name in set(names)]
    wall: dict[str, float] = {}
    stacks = _open_stacks(folder, study, specs, wall)
    dt_s = specs[0].cfg.formulation.dt_s
    while any(runs.rounds < study.episodes for _, runs in stacks):
        for group, runs in stacks:
            if stop.is_set():
                for g, r in stacks:
                    _checkpoint(folder, g, r, wall)
                return None
            if runs.rounds >= study.episodes:
                continue
            report = _train_round(folder, group, runs, wall, dt_s)
            if runs.rounds % study.checkpoint_every == 0 or runs.rounds >= study.episodes:
                _checkpoint(folder, group, runs, wall)
            messages.put(("round", os.getpid(), report))
    return _finish_stacks(folder, stacks, wall)


def _open_stacks(folder: Path, study: Study, specs: list[RunSpec], wall: dict[str, float]) -> list[tuple[list, Any]]:
    """The runs as (group, StackedRuns), each resumed from its checkpoint or started with a config.yaml;
    fills ``wall`` (training wall time so far per run)."""
    from sea_agent.config import to_yaml_dict
    from sea_agent.moved import torch_load
    from sea_agent.sim.stacked import StackedRuns
    from sea_common.provenance import git_revision

    states = {}
    for spec in specs:
        ckpt = folder / spec.name / "checkpoints" / "state.pt"
        if ckpt.is_file():
            states[spec.name] = torch_load(ckpt)
    done = {s.name: int(states[s.name]["episodes_done"]) if s.name in states else 0 for s in specs}
    stacks = []
    for group in _groups(specs, done):
        runs = StackedRuns([s.cfg for s in group], study.env_config(group[0].cfg.formulation.residual_base))
        for k, spec in enumerate(group):
            run_dir = folder / spec.name
            if spec.name in states:
                state = states[spec.name]
                runs.load_run_state(k, state["run"])
                wall[spec.name] = float(state["train_wall_s"])
                for name in ("episodes.csv", "updates.csv"):
                    _truncate(run_dir / name, runs.rounds)
            else:  # from scratch: rows of an attempt that died before its first checkpoint go
                for name in ("episodes.csv", "updates.csv"):
                    _truncate(run_dir / name, 0)
                (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
                record = {"agent": to_yaml_dict(spec.cfg), "study": study.name, "variant": spec.variant,
                          "seed": spec.seed, "git_revision": git_revision(),
                          "started_utc": datetime.now(UTC).isoformat()}
                (run_dir / "config.yaml").write_text(yaml.safe_dump(record, sort_keys=False))
                wall[spec.name] = 0.0
        stacks.append((group, runs))
    return stacks


def _checkpoint(folder: Path, group: list[RunSpec], runs: Any, wall: dict[str, float]) -> None:
    """Saves the state of every run of a stack (a resume continues from it exactly)."""
    for k, spec in enumerate(group):
        _save(folder / spec.name / "checkpoints" / "state.pt",
              {"run": runs.run_state(k), "episodes_done": runs.rounds, "train_wall_s": wall[spec.name]})


def _train_round(folder: Path, group: list[RunSpec], runs: Any, wall: dict[str, float],
                 dt_s: float) -> list[tuple[str, int, float, float]]:
    """One episode of every run of a stack, its rows appended; (name, episode, reward, kl) per run."""
    t0 = time.perf_counter()
    records = runs.train_round()
    round_s = time.perf_counter() - t0
    report = []
    for spec, rec in zip(group, records, strict=True):
        wall[spec.name] += round_s / len(group)
        append_csv_row(folder / spec.name / "episodes.csv", _episode_row(rec, dt_s))
        if rec.update is not None:
            append_csv_row(folder / spec.name / "updates.csv",
                           {"episode": rec.update.episodes_seen - 1, **rec.update.as_dict()})
        report.append((spec.name, rec.episode, rec.metrics.reward_sum,
                       rec.update.kl if rec.update is not None else float("nan")))
    return report


def _finish_stacks(folder: Path, stacks: list[tuple[list, Any]], wall: dict[str, float]) -> list[dict[str, Any]]:
    """Checkpoints and evaluates every trained run (its eval.json); the results for the parent."""
    results = []
    for group, runs in stacks:
        _checkpoint(folder, group, runs, wall)
        for k, spec in enumerate(group):
            ev = _evaluate(spec, runs.learners[k].policy_weights())
            (folder / spec.name / "eval.json").write_text(json.dumps({**ev, "episodes_done": runs.rounds}, indent=2)
                                                          + "\n")
            results.append({"name": spec.name, "eval": ev, "train_wall_s": wall[spec.name]})
    return results


# ---- the parent ------------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse's default prints usage too)
        print(f"experiment: {message}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _fail(message: str) -> NoReturn:
    print(f"experiment: {message}", file=sys.stderr)
    raise SystemExit(EXIT_BAD_INPUT)


def _resolve(args: argparse.Namespace) -> tuple[Study, Path, bool]:
    """The study and its folder, everything checked before anything is written."""
    if args.resume is not None:
        if args.seeds is not None or args.episode_seconds is not None:
            _fail("--resume continues a study as it was set up: --seeds and --episode-seconds do not apply")
        folder = args.resume
        study = study_from_record(folder, args.episodes)
        if _running(folder) is not None:
            _fail(f"{folder} is still running (pid {_running(folder)})")
        if args.study is not None and args.study != study.name:
            _fail(f"{folder} holds study '{study.name}', not '{args.study}'")
        return study, folder, True
    if args.study is None:
        _fail("name a STUDY (e.g. smoke, paper-lr, obs-filter) or --resume DIR")
    study = load_study(find_study(args.study), args.seeds, args.episodes, args.episode_seconds)
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    folder = args.out if args.out is not None else Path("runs") / "experiments" / f"{study.name}-{stamp}"
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        _fail(f"{folder} exists and is not empty: continue it with --resume {folder}, or choose another --out")
    return study, folder, False


def _running(folder: Path) -> int | None:
    """The pid of a live experiment process on this folder (its RUNNING file), else None."""
    try:
        pid = int((folder / "RUNNING").read_text().split()[0])
        os.kill(pid, 0)
    except (OSError, ValueError, IndexError):
        return None
    return pid


def run_study(study: Study, folder: Path, workers: int, resumed: bool, reuse: list[Path] | None = None,
              ray: Any = None) -> int:
    """Start the workers, print progress, write summary and plots; the exit code. ``reuse``: other
    study folders whose runs this study may copy (``reuse_runs``). ``ray``: an ``experiment_ray.RaySession``
    whose Ray tasks train the stacks of the ``workers`` shares instead of local worker processes."""
    try:
        return _run_study(study, folder, workers, resumed, reuse or [], ray)
    finally:
        (folder / "RUNNING").unlink(missing_ok=True)


def _copy_run(src: Path, dst: Path, spec: RunSpec, note: dict[str, Any]) -> None:
    """Give run ``spec`` (folder ``dst``) the results and state of the run in ``src``, which trains
    exactly as it does (equal ``study.run_key``), with its own config.yaml saying where they came from."""
    import shutil

    from sea_agent.config import to_yaml_dict
    from sea_common.provenance import git_revision

    if not (src / "checkpoints" / "state.pt").is_file():
        return
    (dst / "checkpoints").mkdir(parents=True, exist_ok=True)
    for rel in ("episodes.csv", "updates.csv", "eval.json", "checkpoints/state.pt"):
        if (src / rel).is_file():
            tmp = (dst / rel).with_suffix(".tmp")
            shutil.copyfile(src / rel, tmp)
            os.replace(tmp, dst / rel)
    record = {"agent": to_yaml_dict(spec.cfg), "study": spec.study, "variant": spec.variant, "seed": spec.seed,
              "git_revision": git_revision(), **note}
    (dst / "config.yaml").write_text(yaml.safe_dump(record, sort_keys=False))


def _copy_twin(folder: Path, twin: RunSpec, source: str, episodes: int) -> None:
    """A run identical to ``source`` over the study (``identical_runs``) gets the source's results; a
    later, longer resume where the two part trains it on from this state."""
    _copy_run(folder / source, folder / twin.name, twin,
              {"trained_as": source, "why": f"identical to {source} over {episodes} episodes: same seed and "
                                            "config, the same learning rate at every update"})


def _done(run_dir: Path) -> int:
    """Episodes a run folder's checkpoint holds (0 without one)."""
    path = run_dir / "checkpoints" / "state.pt"
    if not path.is_file():
        return 0
    from sea_agent.moved import torch_load

    return int(torch_load(path)["episodes_done"])


def reuse_runs(study: Study, folder: Path, specs: list[RunSpec], others: list[Path]) -> list[str]:
    """Copy into ``folder`` the runs of other study folders that train exactly as runs of this study
    (equal ``run_key`` over this study's length) and got further, but not past this study's length
    (a checkpoint cannot be cut back); the lines to print."""
    lines = []
    candidates = []
    for other in others:
        for ospec in study_from_record(other).runs():
            done = _done(other / ospec.name)
            if done > 0:
                candidates.append((other / ospec.name, ospec, done))
    for spec in specs:
        mine = _done(folder / spec.name)
        key = run_key(spec, study.episodes)
        best = max(((d, p) for p, o, d in candidates
                    if mine < d <= study.episodes and run_key(o, study.episodes) == key), default=None)
        if best is None:
            continue
        done, path = best
        _copy_run(path, folder / spec.name, spec,
                  {"copied_from": f"{path} at episode {done}",
                   "why": "the same seed and config, the same learning rate at every update of this study"})
        lines.append(f"{spec.name} <- {path} ({done} episodes)")
    return lines


def _note_parted(config_path: Path) -> None:
    record = yaml.safe_load(config_path.read_text()) if config_path.is_file() else None
    if isinstance(record, dict) and "trained_as" in record:
        record.pop("why", None)
        record["copied_from"] = record.pop("trained_as")  # its episodes up to the copy are that run's
        config_path.write_text(yaml.safe_dump(record, sort_keys=False))


def _run_study(study: Study, folder: Path, workers: int, resumed: bool, reuse: list[Path], ray: Any) -> int:
    """run_study without the RUNNING marker's removal: the workers and their progress, then the twins and the report."""
    twins = identical_runs(study)
    specs = [s for s in study.runs() if s.name not in twins]
    _prepare_folder(study, folder, specs, reuse, resumed)
    shares = [[s.name for s in specs[i::workers]] for i in range(workers)]
    progress = _Progress(study, folder, specs)
    if ray is None:
        where = f"{workers} worker(s)"
        _print_start(study, folder, where, twins)
        results, errors, stopped = _run_local(folder, study.episodes, shares, progress)
    else:  # the same shares, each of its stacks a Ray task (the same numbers as local workers)
        from sea_lab.experiment_ray import run_tasks, stacks_of

        stacks = stacks_of(study, folder, shares)
        where = f"{len(stacks)} Ray task(s) on {ray.where}"
        _print_start(study, folder, where, twins)
        results, errors, stopped = run_tasks(folder, study.episodes, stacks, progress)
    if errors:
        print(f"[experiment] failed: {errors[0]}", file=sys.stderr)
        return 1
    by_name = {s.name: s for s in study.runs()}
    for twin, source in twins.items():  # (also on Ctrl-C: a twin is as far as its source got)
        _copy_twin(folder, by_name[twin], source, study.episodes)
    if stopped:
        print(f"[experiment] interrupted; every run checkpointed: continue with experiment --resume {folder}",
              flush=True)
        return EXIT_INTERRUPTED
    summary, plots = write_report(study, folder, {r["name"]: r for r in results})
    wall = time.monotonic() - progress.t0
    (folder / "wall_time.txt").write_text(f"{wall:.1f} s on {where}, this session\n")
    print(f"[experiment] {study.name} done in {format_duration(wall)}: {summary}, {len(plots)} plot(s) in "
          f"{folder / 'plots'}", flush=True)
    return 0


def _prepare_folder(study: Study, folder: Path, specs: list[RunSpec], reuse: list[Path], resumed: bool) -> None:
    """study.yaml (the episode count may have grown with --episodes on a resume), the RUNNING marker,
    former copies that now train on their own, and the runs reused from other study folders."""
    if not resumed:
        folder.mkdir(parents=True, exist_ok=True)
    (folder / "study.yaml").write_text(yaml.safe_dump(study_record(study), sort_keys=False))
    (folder / "RUNNING").write_text(f"{os.getpid()}\n")
    for spec in specs:  # a former copy that a longer resume now trains on its own
        _note_parted(folder / spec.name / "config.yaml")
    for line in reuse_runs(study, folder, specs, reuse):
        print(f"[experiment] reused {line}", flush=True)


def _run_local(folder: Path, episodes: int, shares: list[list[str]],
               progress: _Progress) -> tuple[list[dict[str, Any]], list[str], bool]:
    """The shares on worker processes of our own: their results, their errors, and whether they were
    stopped (Ctrl-C, SIGTERM, or another worker's error)."""
    ctx = mp.get_context("spawn")
    messages = ctx.Queue()
    stop = ctx.Event()
    procs = [ctx.Process(target=_worker_main, args=(str(folder), episodes, share, messages, stop),
                         name=f"sea-experiment-{i}", daemon=False) for i, share in enumerate(shares)]
    on_signal = _stop_handler(stop, procs)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    for p in procs:
        p.start()
    try:
        results, errors = _collect(messages, procs, stop, progress)
    finally:
        for p in procs:
            p.join(timeout=60)
        for s, h in old.items():
            signal.signal(s, h)
    return results, errors, stop.is_set()


def _stop_handler(stop: Any, procs: list[Any]) -> Callable[[int, Any], None]:
    """The parent's SIGINT/SIGTERM handler: the first asks the workers to checkpoint and stop, the next kills them."""
    interrupted = {"n": 0}

    def on_signal(signum: int, _frame: Any) -> None:
        interrupted["n"] += 1
        stop.set()
        if interrupted["n"] == 1:
            print("[experiment] stopping: every worker finishes its round and checkpoints its runs "
                  "(Ctrl-C again to kill them; the last periodic checkpoints stay)", flush=True)
        else:
            for p in procs:
                if p.is_alive():
                    p.kill()

    return on_signal


def _print_start(study: Study, folder: Path, where: str, twins: dict[str, str]) -> None:
    """The study's opening lines: its size, where it runs, and the runs trained once for two."""
    print(f"[experiment] {study.name}: {len(study.runs())} runs ({len(study.variants)} variants x {study.seeds} seeds) "
          f"x {study.episodes} episodes of {study.episode_seconds:g} s on {where} -> {folder}",
          flush=True)
    if twins:
        print(f"[experiment] {len(twins)} run(s) train exactly like another over {study.episodes} episodes, "
              "so they are trained once and copied: " + ", ".join(f"{t} = {s}" for t, s in twins.items()),
              flush=True)


class _Progress:
    """The parent's count of episodes done per run, and its progress line with an ETA."""

    def __init__(self, study: Study, folder: Path, specs: list[RunSpec]) -> None:
        from sea_lab.study_report import read_rows

        self.study = study
        self.runs = len(specs)
        self.done_eps = {s.name: 0 for s in specs}
        for s in specs:  # rows so far (resumed, reused; a few past the checkpoint at most: the worker drops those)
            if (folder / s.name / "episodes.csv").is_file():
                self.done_eps[s.name] = len(read_rows(folder / s.name / "episodes.csv"))
        self.total = study.episodes * len(specs)
        self.t0 = time.monotonic()
        self.start_done: int | None = None
        self.last_print = 0

    def round(self, payload: list[tuple[str, int, float, float]]) -> None:
        """A worker's round report; prints every ``progress_every`` episodes per run, and at the end."""
        study = self.study
        for name, episode, _reward, _kl in payload:
            self.done_eps[name] = episode + 1
        done = sum(self.done_eps.values())
        if self.start_done is None:
            self.start_done = done - len(payload)
        per_run = min(self.done_eps.values())
        if done - self.last_print >= study.progress_every * self.runs or per_run >= study.episodes:
            self.last_print = done
            elapsed = time.monotonic() - self.t0
            rate = (done - self.start_done) / elapsed if elapsed > 0 else 0.0
            eta = max(0, self.total - done) / rate if rate > 0 else float("inf")  # inf prints as "--"
            rewards = [r for _, _, r, _ in payload]
            print(f"[experiment] {study.name}: {done}/{self.total} episodes ({100 * done / self.total:.0f} %) | "
                  f"{format_duration(elapsed)} elapsed | ETA {format_duration(eta)} | last round's reward "
                  f"{sum(rewards) / len(rewards):.3f}", flush=True)


def _collect(messages: Any, procs: list[Any], stop: Any, progress: _Progress) -> tuple[list[dict[str, Any]], list[str]]:
    """The workers' messages until every worker has finished (or died); their results and errors."""
    results: list[dict[str, Any]] = []
    finished: set[int] = set()
    errors: list[str] = []
    while len(finished) < len(procs):
        try:
            kind, pid, payload = messages.get(timeout=1.0)
        except queue.Empty:
            for p in procs:
                if not p.is_alive() and p.pid not in finished:
                    finished.add(p.pid)
                    if p.exitcode != 0:
                        errors.append(f"worker {p.pid} died (exit code {p.exitcode})")
            continue
        if kind == "round":
            progress.round(payload)
        elif kind == "done":
            results.extend(payload)
            finished.add(pid)
        elif kind == "stopped":
            finished.add(pid)
        elif kind == "error":
            errors.append(payload)
            finished.add(pid)
            stop.set()
    return results, errors


def write_report(study: Study, folder: Path, results: dict[str, dict[str, Any]] | None = None) -> tuple[Path, list]:
    """summary.csv and plots of a study folder; runs without a current eval.json are evaluated from
    their checkpoint first (an interrupted study reports on what it has)."""
    from sea_agent.ppo.policy import PolicyWeights
    from sea_lab.study_report import write_plots, write_summary

    results = dict(results or {})
    rows = []
    for spec in study.runs():
        run_dir = folder / spec.name
        ckpt = run_dir / "checkpoints" / "state.pt"
        res = results.get(spec.name)
        if res is None and ckpt.is_file():
            run = load_run_policy(run_dir)
            eval_path = run_dir / "eval.json"
            ev = json.loads(eval_path.read_text()) if eval_path.is_file() else {}
            if ev.get("episodes_done") != run.episodes_done:
                ev = {**_evaluate(spec, PolicyWeights(run.version, run.policy)), "episodes_done": run.episodes_done}
                eval_path.write_text(json.dumps(ev, indent=2) + "\n")
            res = {"eval": ev, "train_wall_s": run.train_wall_s}
        res = res or {}
        rows.append({"variant": spec.variant, "seed": spec.seed, "dir": run_dir, "eval": res.get("eval"),
                     "train_wall_s": res.get("train_wall_s")})
    return write_summary(folder, study.name, rows), write_plots(folder, study.name, study.plots, rows)


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="experiment", description=__doc__.splitlines()[0])
    parser.add_argument("study", nargs="?", help="study name (config/experiments/<name>.yaml) or a study YAML path")
    parser.add_argument("--seeds", type=int, help="seeds per variant (default: the study's)")
    parser.add_argument("--episodes", type=int, help="training episodes per run (default: the study's)")
    parser.add_argument("--episode-seconds", type=float, help="episode length [s] (default: the study's)")
    parser.add_argument("--workers", type=int,
                        help="worker processes, one core each (default 1); with --ray: the runs are split into W "
                             "shares as for local workers, each of their stacks a Ray task (default: the Ray CPUs, "
                             "at most the runs); the same W gives the same numbers either way")
    parser.add_argument("--out", type=Path, help="study folder (default runs/experiments/<study>-<date-time>)")
    parser.add_argument("--resume", type=Path, metavar="DIR", help="continue the study in DIR")
    parser.add_argument("--reuse", type=Path, nargs="+", default=[], metavar="STUDY_DIR",
                        help="copy the runs of these study folders that train exactly as runs of this study "
                             "(same seed and config, the same lr at every update) instead of training them")
    parser.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                        help="train on Ray: no ADDRESS starts a local Ray instance (--workers CPUs, default all "
                             "cores); auto, HOST:6379 or ray://HOST:10001 joins a running cluster, whose nodes "
                             "must see the study folder at the same path (a shared filesystem) and have sea_lab "
                             "installed. A task whose worker dies is rerun from its runs' checkpoints")
    parser.add_argument("--report", type=Path, metavar="DIR",
                        help="only write DIR's summary.csv and plots (an interrupted study: from its checkpoints)")
    args = parser.parse_args(_strip_ros_args(list(sys.argv[1:] if argv is None else argv)))
    if args.ray is not None and not _RAY_ADDRESS.match(args.ray):
        _fail(f"--ray {args.ray}: not a Ray address; give none (a local instance), auto, HOST:PORT or "
              "ray://HOST:PORT (a cluster), and STUDY before --ray")
    if args.report is not None:
        if args.ray is not None:
            _fail("--report trains nothing: --ray does not apply")
        try:
            study = study_from_record(args.report)
        except StudyError as exc:
            _fail(str(exc))
        if _running(args.report) is not None:
            _fail(f"{args.report} is still running (pid {_running(args.report)}): stop it first (Ctrl-C checkpoints)")
        from sea_agent.ppo.policy import configure_torch_threads

        configure_torch_threads(1)
        summary, plots = write_report(study, args.report)
        print(f"[experiment] {study.name}: {summary}, {len(plots)} plot(s) in {args.report / 'plots'}")
        return 0
    try:
        study, folder, resumed = _resolve(args)
    except StudyError as exc:
        _fail(str(exc))
    n_runs = len(study.runs()) - len(identical_runs(study))
    if args.workers is not None and not 1 <= args.workers <= n_runs:
        _fail(f"--workers {args.workers}: between 1 and the study's {n_runs} runs to train")
    for other in args.reuse:
        if not (other / "study.yaml").is_file():
            _fail(f"--reuse {other}: not a study folder (no study.yaml): give folders an experiment wrote")
        try:
            study_from_record(other)
        except StudyError as exc:
            _fail(f"--reuse: {exc}")
        if other.resolve() == folder.resolve():
            _fail(f"--reuse {other}: that is this study's own folder")
        if _running(other) is not None:
            _fail(f"--reuse {other} is still running (pid {_running(other)}): reuse it when it has stopped")
    if args.ray is None:
        return run_study(study, folder, args.workers or 1, resumed, args.reuse)
    session = _connect_ray(args.ray, args.workers)
    try:
        return run_study(study, folder, args.workers or min(n_runs, session.cpus), resumed, args.reuse, session)
    finally:
        session.close()


def _connect_ray(address: str, workers: int | None) -> Any:
    """The Ray session of ``--ray ADDRESS`` (a local instance of ``workers`` CPUs, or a cluster); bad
    input (Ray missing, no cluster there) exits 2 before anything is written."""
    try:
        from sea_lab import experiment_ray
    except ModuleNotFoundError as exc:
        if exc.name is None or exc.name.split(".")[0] != "ray":
            raise
        _fail("--ray needs Ray, which is not installed: pip install 'ray==2.61.0' (the version "
              "requirements/python.txt pins)")
    try:
        return experiment_ray.connect(address, workers)
    except experiment_ray.RayStudyError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        print(f"experiment: --ray {address}: interrupted while Ray started or connected; nothing written",
              file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None


if __name__ == "__main__":
    sys.exit(main())
