"""`ros2 run sea_lab compare --policies RUN_OR_CKPT... [--baselines ...]`: every controller, same plants, one table.

``--through-graph`` runs the same episodes through the node graph and scores them from their bags: this
module checks the command line, then becomes ``python -m sea_lab.graph_compare`` (the same arguments);
that module uses ``setup``, ``Row`` and ``report`` from here, so the two import each other in one direction.

API:

- ``CONDITIONS``: trajectory (0.1 Hz sine, 50 N chirp 0.05 -> 0.35 Hz, the OOD sines 0.035 and 0.5 Hz)
  x encoder offset (0, 0.1 rad) x plant (nominal, perturbed: ``scenarios.perturbed_plant``).
- ``Contender``: a named controller: a baseline, or a PPO policy group (one checkpoint per training
  seed: ``NAME=CKPT,CKPT`` on the command line; a run folder's newest checkpoint; a study run's latest
  state; ``STUDY_DIR:VARIANT`` for every seed of a study's variant).
- ``evaluate(contenders, conditions, seeds, seconds) -> list[Row]``: every contender x condition x
  plant seed (x training seed) in-process (``scenarios.run_baseline`` / ``run_policy``).
- ``summarise(rows) -> list[dict]``: one row per contender x condition: MAE, max overshoot (mean and
  95 % t interval over training seeds, each first averaged over its plant seeds; over the plant seeds
  for a baseline; column ``interval``), e-stops, boundary hits, and for the chirp the error per
  0.05 Hz bin; ``write_tables(summary, out)``: table.csv and table.md.
- ``plot_figures(...)``: the paper's Fig. 5 a/b/c (fig5a_tracking_0.1hz.png, fig5b_chirp.png,
  fig5c_error_vs_frequency.png).
- ``build_parser()``, ``setup(argv) -> Setup`` (checked options, contenders, conditions, plant seeds),
  ``report(rows, setup)`` (tables and figures): what both modes share.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sea_agent.config import AgentConfig, from_ros_parameters, load_agent_config
from sea_agent.control.baselines import BASELINES, BaselineError, baseline_controller
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.policy import FastPolicy, PolicyWeights, configure_torch_threads
from sea_agent.sim.env import load_plant
from sea_agent.sim.scenarios import Outcome, mean_ci95, perturbed_plant, run_baseline, run_policy
from sea_common.packages import PackageError, package_prefix
from sea_lab.stats import Interval, format_interval, nested_interval
from sea_lab.study import StudyError, is_study_run, load_run_policy, variant_runs
from sea_task.trajectory import ChirpTrajectory, SineTrajectory, chirp_for

EVAL_SEED = 777_000  # first plant seed of the evaluation (bench_learning's; never a training or tuning seed)
ENCODER_OFFSET_RAD = 0.1  # the paper's largest encoder slip
BIN_EDGES_HZ = np.round(np.arange(0.05, 0.3501, 0.05), 3)  # the chirp's 0.05 Hz bins


class CompareError(ValueError):
    """Bad input to compare; the message names it."""


@dataclass(frozen=True)
class Condition:
    trajectory: str  # "sine 0.1", "chirp", ...
    encoder_offset_rad: float = 0.0
    perturbed: bool = False

    @property
    def label(self) -> str:
        parts = [self.trajectory]
        if self.encoder_offset_rad:
            parts.append(f"offset {self.encoder_offset_rad:g} rad")
        if self.perturbed:
            parts.append("perturbed plant")
        return ", ".join(parts)


TRAJECTORIES = ("sine 0.1", "chirp", "sine 0.035", "sine 0.5")
CONDITIONS = tuple(Condition(t, off, pert) for pert in (False, True) for off in (0.0, ENCODER_OFFSET_RAD)
                   for t in TRAJECTORIES)


def make_trajectory(spec: str, cfg: AgentConfig, seconds: float) -> SineTrajectory | ChirpTrajectory:
    words = spec.split()
    if words[0] == "chirp":
        return chirp_for(cfg.formulation, seconds)
    return SineTrajectory(float(words[1]), cfg.formulation.force_amplitude_n)


@dataclass
class Contender:
    """A controller under test: a baseline (factory of fresh controllers) or PPO policies (one per training seed)."""

    name: str
    kind: str  # "baseline" | "ppo"
    make: Callable[[], Callable] | None = None
    policies: list[tuple[str, FastPolicy]] = field(default_factory=list)  # (checkpoint path, policy)
    cfg: AgentConfig | None = None
    sources: list[str] = field(default_factory=list)  # run folders (for Fig. 5a's checkpoint series)


def _load_study_run(run_dir: Path) -> tuple[Path, FastPolicy, AgentConfig]:
    """A study run's latest policy (an experiment's DIR/<variant>-s<seed>/), with the run's own config."""
    try:
        run = load_run_policy(run_dir)
    except StudyError as exc:
        raise CompareError(str(exc)) from exc
    _check_layout(run_dir, run.policy, run.spec.cfg)
    policy = FastPolicy(run.spec.cfg)
    _load_weights(run_dir, policy, PolicyWeights(run.version, run.policy))
    return run_dir, policy, run.spec.cfg


def _check_layout(path: Path, policy_sd: dict, cfg: AgentConfig) -> None:
    widths = [v.shape[1] for k, v in policy_sd.items() if k.endswith("weight") and getattr(v, "ndim", 0) == 2]
    want = cfg.formulation.obs_dim
    if widths and widths[0] != want:
        layout = "q, q_dot, q_ddot, F, F_d" + (", base command" if cfg.formulation.residual else "")
        raise CompareError(f"{path}: its policy takes {widths[0]} observations, its config gives {want} "
                           f"({layout}): a checkpoint of another observation layout")


def _load_weights(path: Path, policy: FastPolicy, weights: PolicyWeights) -> None:
    try:
        policy.load(weights)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise CompareError(f"{path}: its policy network does not fit this code's layout ({first})") from exc


def load_policy(arg: str, base_cfg: AgentConfig) -> tuple[Path, FastPolicy, AgentConfig]:
    """A checkpoint (or a run folder's newest, or a study run's latest) as a deterministic FastPolicy;
    CompareError naming the problem."""
    if is_study_run(Path(arg)):
        return _load_study_run(Path(arg))
    try:
        path = ckpt.resolve(arg)
        state = ckpt.load(path)
    except ckpt.CheckpointError as exc:
        raise CompareError(str(exc)) from exc
    try:
        cfg = from_ros_parameters(state.config) if state.config else base_cfg
    except ValueError as exc:
        raise CompareError(f"{path}: its config does not fit this code ({exc}): another observation layout "
                           "or version") from exc
    _check_layout(path, state.learner["policy"], cfg)
    policy = FastPolicy(cfg)
    _load_weights(path, policy, ckpt.policy_weights(state))
    return path, policy, cfg


def _expand(item: str) -> list[str]:
    """``STUDY_DIR:VARIANT`` -> that variant's run folders (its training seeds); anything else as it is."""
    folder, sep, variant = item.rpartition(":")
    if not sep or not folder or not (Path(folder) / "study.yaml").is_file():
        return [item]
    try:
        return [str(p) for p in variant_runs(Path(folder), variant)]
    except StudyError as exc:
        raise CompareError(str(exc)) from exc


def parse_policies(specs: Sequence[str], base_cfg: AgentConfig) -> list[Contender]:
    """``NAME=A,B`` (training seeds of one controller) or a bare path (named after its run folder)."""
    out: list[Contender] = []
    for spec in specs:
        name, _, paths = spec.rpartition("=")
        items = [q for p in paths.split(",") if p for q in _expand(p)]
        if not items:
            raise CompareError(f"--policies {spec!r}: no checkpoint or run folder")
        loaded = [load_policy(p, base_cfg) for p in items]
        label = name or f"ppo:{ckpt.run_folder_of(loaded[0][0]).name}"
        cfg = loaded[0][2]
        out.append(Contender(label, "ppo", policies=[(str(p), pol) for p, pol, _ in loaded], cfg=cfg,
                             sources=items))
    return out


def parse_baselines(text: str) -> list[Contender]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    out = []
    for n in names:
        if n not in BASELINES:
            raise CompareError(f"unknown baseline {n!r}: use {', '.join(BASELINES)}")
        try:
            out.append(Contender(n, "baseline", make=baseline_controller(n)))
        except BaselineError as exc:
            raise CompareError(f"baseline {n}: {exc}") from exc
    return out


@dataclass
class Row:
    """One episode."""

    contender: str
    condition: Condition
    plant_seed: int
    train_index: int  # which training seed's policy (0 for baselines)
    outcome: Outcome


def evaluate(contenders: Sequence[Contender], conditions: Sequence[Condition], seeds: Sequence[int],
             seconds: float, cfg: AgentConfig, log: Callable[[str], None] = print) -> list[Row]:
    nominal = load_plant()
    rows: list[Row] = []
    t0 = time.perf_counter()
    for cond in conditions:
        for c in contenders:
            ccfg = c.cfg or cfg
            traj = make_trajectory(cond.trajectory, ccfg, seconds)
            for seed in seeds:
                plant = perturbed_plant(nominal, seed) if cond.perturbed else nominal
                kw = dict(seconds=seconds, plant=plant, encoder_offset_rad=cond.encoder_offset_rad, keep_trace=True)
                if c.kind == "baseline":
                    assert c.make is not None
                    rows.append(Row(c.name, cond, seed, 0, run_baseline(ccfg, c.make(), traj, seed, **kw)))
                else:
                    for i, (_, pol) in enumerate(c.policies):
                        rows.append(Row(c.name, cond, seed, i, run_policy(ccfg, pol, traj, seed, **kw)))
            done = [r for r in rows if r.contender == c.name and r.condition == cond]
            log(f"{c.name:>12} | {cond.label:<40} | MAE {np.mean([r.outcome.mae_n for r in done]):6.1f} N | "
                f"e-stops {sum(r.outcome.estop for r in done)} | {time.perf_counter() - t0:.0f} s")
    return rows


def chirp_bins(o: Outcome) -> list[float]:
    """Mean |F_d - F| per BIN_EDGES_HZ bin of the chirp's instantaneous frequency (the end joins the last)."""
    err = np.abs(o.desired_n - o.force_n)
    which = np.clip(np.digitize(o.frequency_hz, BIN_EDGES_HZ) - 1, 0, len(BIN_EDGES_HZ) - 2)
    return [float(err[which == i].mean()) if np.any(which == i) else math.nan for i in range(len(BIN_EDGES_HZ) - 1)]


def bin_names() -> list[str]:
    return [f"err_{a:.2f}_{b:.2f}hz_n" for a, b in itertools.pairwise(BIN_EDGES_HZ)]


def _interval(sel: Sequence[Row], score: Callable[[Outcome], float]) -> Interval:
    """A score's mean and 95 % t interval: over training seeds (each first averaged over its plant
    seeds), or over the plant seeds where there is one training seed (a baseline)."""
    by_seed: dict[int, list[float]] = {}
    for r in sel:
        by_seed.setdefault(r.train_index, []).append(score(r.outcome))
    return nested_interval(by_seed)


def summarise(rows: Sequence[Row]) -> list[dict]:
    """One row per contender x condition: MAE and max overshoot (mean and 95 % t interval, see
    ``stats.nested_interval``; the column ``interval`` says what it is over), e-stops and boundary hits
    (totals), and for the chirp the mean error per bin over all the row's episodes."""
    out = []
    keys = list(dict.fromkeys((r.contender, r.condition) for r in rows))
    for name, cond in keys:
        sel = [r for r in rows if r.contender == name and r.condition == cond]
        mae = _interval(sel, lambda o: o.mae_n)
        ovs = _interval(sel, lambda o: o.max_overshoot_pct)
        # The two differ only where a score is non-finite in some episodes; then the row names both.
        kind = mae.label if mae.label == ovs.label else f"MAE: {mae.label}; overshoot: {ovs.label}"
        row = {"controller": name, "condition": cond.label, "trajectory": cond.trajectory,
               "encoder_offset_rad": cond.encoder_offset_rad, "plant": "perturbed" if cond.perturbed else "nominal",
               "episodes": len(sel), "plant_seeds": len({r.plant_seed for r in sel}),
               "training_seeds": len({r.train_index for r in sel}), "interval": kind,
               "mae_n": mae.mean, "mae_ci95_n": mae.half_width,
               "max_overshoot_pct": ovs.mean, "max_overshoot_ci95_pct": ovs.half_width,
               "estops": sum(r.outcome.estop for r in sel),
               "boundary_hits": sum(r.outcome.boundary_hits for r in sel)}
        bins = np.array([chirp_bins(r.outcome) for r in sel]) if cond.trajectory == "chirp" else None
        for i, b in enumerate(bin_names()):
            row[b] = float(np.nanmean(bins[:, i])) if bins is not None else math.nan
        out.append(row)
    return out


def write_tables(summary: Sequence[dict], out: Path, command: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "table.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(summary[0]))
        w.writeheader()
        for row in summary:
            w.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in row.items()})
    lines = [f"Written by `{command}`.", "",
             "MAE and max overshoot: mean ± 95 % t interval. A controller of several training seeds (PPO): over",
             "its training seeds, each seed's episodes first averaged over the plant seeds (n = training seeds).",
             "A baseline, or PPO of one training seed: over the plant seeds (n = plant seeds). The column",
             "\"interval\" says which. e-stops and boundary hits: totals over all the row's episodes.", "",
             "| controller | condition | episodes | MAE [N] | max overshoot [%] | interval | e-stops | boundary hits |",
             "|---|---|---|---|---|---|---|---|"]
    for r in summary:
        mae = format_interval(r["mae_n"], r["mae_ci95_n"])
        ovs = format_interval(r["max_overshoot_pct"], r["max_overshoot_ci95_pct"], 0)
        lines.append(f"| {r['controller']} | {r['condition']} | {r['episodes']} | {mae} | {ovs} | {r['interval']} |"
                     f" {r['estops']} | {r['boundary_hits']} |")
    chirps = [r for r in summary if r["trajectory"] == "chirp"]
    if chirps:
        names = bin_names()
        heads = [f"{a:.2f}-{b:.2f} Hz" for a, b in itertools.pairwise(BIN_EDGES_HZ)]
        lines += ["", "Chirp: mean |F_d - F| [N] per 0.05 Hz bin of the instantaneous frequency", "",
                  "| controller | condition | " + " | ".join(heads) + " |", "|---|---|" + "---|" * len(heads)]
        for r in chirps:
            lines.append(f"| {r['controller']} | {r['condition']} | " + " | ".join(f"{r[n]:.1f}" for n in names) + " |")
    (out / "table.md").write_text("\n".join(lines) + "\n")


def plot_figures(rows: Sequence[Row], contenders: Sequence[Contender], cfg: AgentConfig, seconds: float,
                 seed: int, out: Path, max_checkpoints: int = 4) -> list[Path]:
    """Fig. 5 a/b/c of the paper, from the nominal-plant, no-offset conditions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nominal = [r for r in rows if not r.condition.perturbed and r.condition.encoder_offset_rad == 0.0]
    figures = _Figures(plt, nominal, cfg.formulation.dt_s, seed)
    return [_plot_tracking(figures, contenders, cfg, seconds, out, max_checkpoints),
            _plot_chirp(figures, contenders, out),
            _plot_error_vs_frequency(figures, contenders, cfg, out)]


@dataclass(frozen=True)
class _Figures:
    """What the three figures share: pyplot, the nominal rows, the time step and the plant seed they show."""

    plt: Any  # matplotlib.pyplot, imported by plot_figures (only when plotting)
    nominal: list[Row]
    dt_s: float
    seed: int

    def first(self, name: str, traj: str) -> Outcome | None:
        """The outcome of `name` on `traj` at the shown plant seed, first training seed (None: not run)."""
        for r in self.nominal:
            if (r.contender == name and r.condition.trajectory == traj and r.plant_seed == self.seed
                    and r.train_index == 0):
                return r.outcome
        return None

    def t_axis(self, o: Outcome) -> np.ndarray:
        """The time of each step of an outcome [s]."""
        return np.arange(1, len(o.desired_n) + 1) * self.dt_s

    def save(self, fig: Any, path: Path) -> Path:
        """Lays out, writes and closes a figure; its path."""
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        self.plt.close(fig)
        return path


def _tracking_series(figures: _Figures, contenders: Sequence[Contender], cfg: AgentConfig, seconds: float,
                     max_checkpoints: int) -> tuple[list[tuple[str, Outcome]], str]:
    """Fig. 5a's curves (a PPO run's checkpoints, else each PPO's final; then the baselines) and its title."""
    ppo = [c for c in contenders if c.kind == "ppo"]
    series: list[tuple[str, Outcome]] = []
    if ppo:
        run = ppo[0].sources[0]
        ckpts = ckpt.list_checkpoints(Path(run) / "checkpoints") if Path(run).is_dir() else []
        pick = [ckpts[int(i)] for i in np.unique(np.linspace(0, len(ckpts) - 1, min(max_checkpoints, len(ckpts))))]
        for p in pick or []:
            _, pol, pcfg = load_policy(str(p), cfg)
            o = run_policy(pcfg, pol, SineTrajectory(0.1, cfg.formulation.force_amplitude_n), figures.seed, seconds,
                           keep_trace=True)
            series.append((f"PPO after {ckpt.load(p).completed} episodes", o))
        if not series:  # no checkpoint series (a study run keeps its latest state only): each PPO's final
            series += [(c.name, o) for c in ppo if (o := figures.first(c.name, "sine 0.1")) is not None]
        title = f"0.1 Hz, 50 N: {ppo[0].name} after increasing training"
    else:
        title = "0.1 Hz, 50 N: the baselines (no PPO checkpoint given)"
    for c in contenders:
        if c.kind == "baseline" and (o := figures.first(c.name, "sine 0.1")) is not None:
            series.append((c.name, o))
    return series, title


def _plot_tracking(figures: _Figures, contenders: Sequence[Contender], cfg: AgentConfig, seconds: float,
                   out: Path, max_checkpoints: int) -> Path:
    """Fig. 5a: 0.1 Hz tracking after increasing training (a PPO run's checkpoints; else every controller)."""
    fig, ax = figures.plt.subplots(figsize=(10, 4.5))
    series, title = _tracking_series(figures, contenders, cfg, seconds, max_checkpoints)
    if series:
        ax.plot(figures.t_axis(series[0][1]), series[0][1].desired_n, color="k", lw=1.4, label="F_d")
        for label, o in series:
            ax.plot(figures.t_axis(o), o.force_n, lw=0.8, label=f"{label} (MAE {o.mae_n:.1f} N)")
    ax.set(xlabel="time [s]", ylabel="force [N]", title=title)
    ax.legend(fontsize=8, loc="upper right")
    return figures.save(fig, out / "fig5a_tracking_0.1hz.png")


def _plot_chirp(figures: _Figures, contenders: Sequence[Contender], out: Path) -> Path:
    """Fig. 5b: chirp tracking, PPO against each baseline (one panel per baseline)."""
    ppo = [c for c in contenders if c.kind == "ppo"]
    baselines = [c for c in contenders if c.kind == "baseline"]
    panels = baselines or ppo
    fig, axes = figures.plt.subplots(len(panels), 1, figsize=(11, 2.8 * len(panels)), sharex=True, squeeze=False)
    for a, c in zip(axes[:, 0], panels, strict=True):
        o = figures.first(c.name, "chirp")
        if o is None:
            continue
        a.plot(figures.t_axis(o), o.desired_n, color="k", lw=1.2, label="F_d (chirp 0.05 -> 0.35 Hz)")
        if ppo and (p := figures.first(ppo[0].name, "chirp")) is not None and c.kind == "baseline":
            a.plot(figures.t_axis(p), p.force_n, color="C0", lw=0.8, label=f"{ppo[0].name} (MAE {p.mae_n:.1f} N)")
        a.plot(figures.t_axis(o), o.force_n, color="C3", lw=0.8, alpha=0.85, label=f"{c.name} (MAE {o.mae_n:.1f} N)")
        a.set_ylabel("force [N]")
        a.legend(fontsize=8, loc="upper left")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Chirp tracking" + (f": {ppo[0].name} against each baseline" if ppo and baselines else ""))
    return figures.save(fig, out / "fig5b_chirp.png")


def _plot_error_vs_frequency(figures: _Figures, contenders: Sequence[Contender], cfg: AgentConfig,
                             out: Path) -> Path:
    """Fig. 5c: absolute error against frequency: chirp bins and the sines (in- and out-of-distribution)."""
    nominal = figures.nominal
    fig, ax = figures.plt.subplots(figsize=(8, 4.5))
    centers = 0.5 * (BIN_EDGES_HZ[:-1] + BIN_EDGES_HZ[1:])
    for i, c in enumerate(contenders):
        sel = [r for r in nominal if r.contender == c.name and r.condition.trajectory == "chirp"]
        if sel:
            b = np.array([chirp_bins(r.outcome) for r in sel])
            stats = [mean_ci95(b[:, j]) for j in range(b.shape[1])]
            ax.errorbar(centers, [s[0] for s in stats], yerr=[0 if not math.isfinite(s[1]) else s[1] for s in stats],
                        fmt="o-", color=f"C{i}", capsize=3, label=f"{c.name}: chirp")
        sines = _sine_errors(nominal, c.name)
        if sines:
            ax.plot([s[0] for s in sines], [s[1] for s in sines], "s", color=f"C{i}", mfc="none", ms=8,
                    label=f"{c.name}: sines")
    ax.axvspan(cfg.formulation.freq_min_hz, cfg.formulation.freq_max_hz, color="0.93", zorder=0,
               label="training range")
    ax.set(xlabel="frequency [Hz]", ylabel="mean |F_d - F| [N]", title="Absolute error against frequency")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=2)
    return figures.save(fig, out / "fig5c_error_vs_frequency.png")


def _sine_errors(nominal: Sequence[Row], name: str) -> list[tuple[float, float]]:
    """(frequency, mean MAE) of each sine `name` ran, by frequency."""
    sines = []
    for traj in TRAJECTORIES:
        if traj.startswith("sine"):
            vals = [r.outcome.mae_n for r in nominal if r.contender == name and r.condition.trajectory == traj]
            if vals:
                sines.append((float(traj.split()[1]), mean_ci95(vals)[0]))
    sines.sort()
    return sines


def build_parser() -> argparse.ArgumentParser:
    """compare's command line (also ``sea_lab.graph_compare``'s: the same options in both modes)."""
    p = argparse.ArgumentParser(prog="ros2 run sea_lab compare", description=__doc__.splitlines()[0])
    p.add_argument("--policies", nargs="*", default=[], metavar="RUN_OR_CKPT",
                   help="checkpoints, run folders or study runs; NAME=A,B groups training seeds of one controller; "
                        "STUDY_DIR:VARIANT is every seed of a study variant")
    p.add_argument("--baselines", default=",".join(BASELINES), help=f"comma-separated, of {', '.join(BASELINES)}")
    p.add_argument("--seeds", type=int, default=5, help="plant seeds per condition (default 5)")
    p.add_argument("--episode-seconds", type=float, default=60.0, help="episode length [s] (default 60)")
    p.add_argument("--trajectories", default=",".join(TRAJECTORIES),
                   help=f"comma-separated subset of {', '.join(TRAJECTORIES)} (default all)")
    p.add_argument("--conditions", default="all", choices=("all", "nominal"),
                   help="all: x encoder offset x perturbed plant (default); nominal: neither")
    p.add_argument("--out", type=Path, default=Path("runs/compare"), help="output folder (default runs/compare)")
    p.add_argument("--through-graph", action="store_true",
                   help="run every episode through the node graph (sea_sim in lockstep, driver, supervisor, "
                        "recorder, the controller's node) and score it from its bag (OUT/graph/)")
    return p


@dataclass
class Setup:
    """A checked command line: what to run, and the line that table.md quotes."""

    opts: argparse.Namespace
    command: str
    cfg: AgentConfig
    contenders: list[Contender]
    conditions: list[Condition]
    seeds: list[int]


def setup(argv: Sequence[str]) -> Setup:
    """Parse and check the command line, load the contenders; CompareError naming what is wrong."""
    opts = build_parser().parse_args(list(argv))
    trajs = [t.strip() for t in opts.trajectories.split(",") if t.strip()]
    if opts.seeds < 1 or not (math.isfinite(opts.episode_seconds) and opts.episode_seconds > 0):
        raise CompareError("--seeds must be >= 1 and --episode-seconds > 0")
    bad = [t for t in trajs if t not in TRAJECTORIES]
    if bad or not trajs:
        raise CompareError(f"unknown trajectory {bad[0] if bad else ''!r}: use {', '.join(TRAJECTORIES)}")
    cfg = load_agent_config()
    configure_torch_threads(1)
    contenders = parse_policies(opts.policies, cfg) + (parse_baselines(opts.baselines) if opts.baselines else [])
    if not contenders:
        raise CompareError("nothing to compare: give --policies and/or --baselines")
    conditions = [c for c in CONDITIONS if c.trajectory in trajs
                  and (opts.conditions == "all" or not (c.perturbed or c.encoder_offset_rad))]
    seeds = [EVAL_SEED + i for i in range(opts.seeds)]
    return Setup(opts, "ros2 run sea_lab compare " + shlex.join(argv), cfg, contenders, conditions, seeds)


def report(rows: Sequence[Row], s: Setup, max_checkpoints: int = 4) -> None:
    """table.md, table.csv and Fig. 5 a/b/c of the episodes in OUT (the same for both modes)."""
    write_tables(summarise(rows), s.opts.out, s.command)
    figs = plot_figures(rows, s.contenders, s.cfg, s.opts.episode_seconds, s.seeds[0], s.opts.out,
                        max_checkpoints=max_checkpoints)
    print(f"wrote {s.opts.out / 'table.md'}, {s.opts.out / 'table.csv'}, " + ", ".join(str(f) for f in figs))


GRAPH_MODULE = "sea_lab.graph_compare"  # --through-graph's loop


def exec_through_graph(argv: Sequence[str]) -> None:
    """Replace this process by ``python -m sea_lab.graph_compare ARGV`` (returns only if it cannot)."""
    try:
        package_prefix("sea_bringup")
    except PackageError as exc:
        raise CompareError(f"--through-graph needs sea_bringup: {exc} (make setup)") from None
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, [sys.executable, "-m", GRAPH_MODULE, *argv])


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    try:
        s = setup(argv)
        if s.opts.through_graph:
            exec_through_graph(argv)
    except CompareError as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    rows = evaluate(s.contenders, s.conditions, s.seeds, s.opts.episode_seconds, s.cfg)
    report(rows, s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
