"""`ros2 run sea_data analyze RUN_OR_BAGS`: per-episode metrics and the paper's plots, from bags alone."""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from sea_common import topics
from sea_common.cli import strip_ros_args as _strip_ros_args
from sea_data.bags import (
    EPISODE_TOPIC,
    EVENT_ABORT,
    EVENT_END,
    EVENT_NAMES,
    EVENT_PAUSE,
    EVENT_RESUME,
    EVENT_START,
    EVENT_UPDATE,
    LEARNER_FIELDS,
    BagError,
    BagInfo,
    bag_info,
    default_typestore,
    find_bag_dirs,
    open_bag,
)
from sea_data.dataset import SOURCE_NAMES, RecordedEpisode, load_episode, summary_of
from sea_task.reward import REWARD_DIVISOR, episode_metrics
from sea_task.trajectory import TrajectoryError, trajectory_from_label

KL_WARN = 0.02  # spec: a KL above 0.02 repeatedly early on predicted a run that would not converge
ARMED_STATES = (1,)  # SafetyStatus.STATE_ARMED: anything else is the safety layer acting


class AnalyzeError(Exception):
    """The analysis cannot run at all (no bags); the message says what to pass instead."""


def _safety_state_names() -> dict[int, str]:
    consts = default_typestore().fielddefs["sea_msgs/msg/SafetyStatus"][0]
    return {int(value): name.removeprefix("STATE_") for name, _, value in consts if name.startswith("STATE_")}


# ---- scanning the bags (a light pass: events, safety status, the command source) --------------------


@dataclass
class EpisodeRow:
    """One line of the metrics table."""

    episode: int
    bag: str
    kind: str  # "train" (used for learning) or "eval"
    trajectory: str
    frequency_hz: float
    source: str  # AGENT, PID, ... (of /agent/current_cmd)
    policy_version: int
    start_min: float  # ROS time since the run's first episode started [min]
    steps: int
    reward: float
    mae_n: float
    overshoot_pct: float
    safety_events: int  # from the END summary
    safety_transitions: int  # entries into a state other than ARMED seen in the bag
    end: str  # END, ABORT, or why the bag was closed without one
    end_reason: str
    entropy: float
    approx_kl: float
    lr: float
    wall_time_s: float
    sim_time_s: float
    recomputed: bool  # reward/MAE/overshoot computed from the bag's ticks (no summary, or --recompute)


@dataclass
class RunScan:
    """What the light pass over all bags found."""

    rows: list[EpisodeRow] = field(default_factory=list)
    bag_paths: dict[str, Path] = field(default_factory=dict)  # row.bag -> folder
    safety: list[tuple[int, int, str]] = field(default_factory=list)  # stamp_ns, state, reason (all bags)
    events: list[tuple[int, int, int]] = field(default_factory=list)  # stamp_ns, event, episode
    skipped: list[str] = field(default_factory=list)
    t0_ns: int = 0
    end_ns: int = 0  # newest stamp seen (the end of the timeline)
    loaded: dict[str, RecordedEpisode | None] = field(default_factory=dict)  # full reads, by bag name
    updates: dict[int, dict[str, float]] = field(default_factory=dict)  # EVENT_UPDATE learner fields


def _light_read(info: BagInfo) -> tuple[list[tuple[int, Any]], list[tuple[int, Any]], str]:
    """Episode events, safety status messages and the command source of one bag."""
    events: list[tuple[int, Any]] = []
    status: list[tuple[int, Any]] = []
    source = ""
    with open_bag(info.path) as reader:
        # An empty connection list means "all" to rosbags: only ask for topics the bag has.
        conns = [c for c in reader.connections if c.topic in (EPISODE_TOPIC, topics.SAFETY_STATUS.name)]
        for conn, stamp, raw in reader.messages(connections=conns) if conns else ():
            msg = reader.deserialize(raw, conn.msgtype)
            (events if conn.topic == EPISODE_TOPIC else status).append((stamp, msg))
        cmd = [c for c in reader.connections if c.topic == topics.AGENT_COMMAND.name]
        sources: list[int] = []
        for n, (conn, _, raw) in enumerate(reader.messages(connections=cmd) if cmd else ()):
            sources.append(int(reader.deserialize(raw, conn.msgtype).source))
            if n >= 50:  # the producer does not change within an episode; a sample is enough
                break
        if sources:
            common = max(set(sources), key=sources.count)
            source = SOURCE_NAMES.get(common, str(common))
    return events, status, source


def _nan(value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return math.nan
    return out if math.isfinite(out) else math.nan


def tracking_metrics(ep: RecordedEpisode) -> tuple[float, float, float]:
    """(episode reward, MAE [N], max overshoot [% of amplitude]) computed from an episode's ticks."""
    f_d, f = ep.ticks["desired_force_n"], ep.ticks["force_n"]
    ok = np.isfinite(f_d) & np.isfinite(f)
    if not np.any(ok):
        return math.nan, math.nan, math.nan
    amplitude = float(np.max(np.abs(f_d[ok])))
    metrics = episode_metrics(f_d[ok], f[ok], amplitude, REWARD_DIVISOR)
    return metrics.reward_sum, metrics.mae_n, metrics.max_overshoot_pct


def scan_run(paths: Sequence[Path | str], recompute: bool = False, log: Any = print) -> RunScan:
    """Read the metadata and the light topics of every bag under paths; one row per episode bag.

    Args:
        paths: run folders, bags folders or bag folders.
        recompute: compute reward, MAE and overshoot from the ticks of every episode (slow:
            reads each bag in full) instead of taking the END summary.
        log: where the lines about skipped bags go.

    Raises:
        AnalyzeError: no readable bag under paths.
    """
    try:
        dirs = find_bag_dirs(paths)
    except BagError as exc:
        raise AnalyzeError(str(exc)) from exc
    scan = RunScan()
    starts: list[int] = []
    pending = [bag for path in dirs if (bag := _scan_bag(scan, starts, path)) is not None]
    if not pending and not scan.safety:
        raise AnalyzeError(f"no readable episode bags under {', '.join(str(p) for p in paths)}"
                           + (f" ({len(scan.skipped)} skipped)" if scan.skipped else ""))
    scan.t0_ns = min(starts) if starts else min((i.start_ns for i, *_ in pending), default=0)
    _add_rows(scan, pending, recompute)
    scan.rows.sort(key=lambda r: (r.start_min, r.episode))
    scan.safety.sort()
    scan.events.sort()
    for line in scan.skipped:
        log(line)
    return scan


_PendingBag = tuple[BagInfo, list[tuple[int, Any]], list[tuple[int, Any]], str]  # info, events, status, source


def _scan_bag(scan: RunScan, starts: list[int], path: Path) -> _PendingBag | None:
    """The light read of one bag into `scan` (its safety status, events, updates; START stamps into
    `starts`); the bag, if it holds an episode's row (None: skipped, or no episode in it)."""
    info = bag_info(path)
    if not info.complete:
        scan.skipped.append(f"{path.name}: skipped: {info.problem}")
        return None
    try:
        events, status, source = _light_read(info)
    except BagError as exc:
        scan.skipped.append(f"{path.name}: skipped: {exc}")
        return None
    for stamp, msg in status:
        scan.safety.append((stamp, int(msg.state), str(msg.reason)))
    scan.end_ns = max(scan.end_ns, info.start_ns + info.duration_ns)
    for stamp, msg in events:
        scan.events.append((stamp, int(msg.event), int(msg.episode)))
        if msg.event == EVENT_START:
            starts.append(stamp)
        elif msg.event == EVENT_UPDATE:
            # Episode k's update arrives during episode k+1 (or after the last one, in a
            # between bag): its learner fields belong to episode k's row.
            scan.updates[int(msg.episode)] = {name: float(getattr(msg, name)) for name in LEARNER_FIELDS}
    # Episode bags, and plain bags (not the recorder's, `ros2 bag record` say) with ticks in them.
    if info.kind == "episode" or (info.kind == "" and (events or topics.FORCE.name in info.counts)):
        return info, events, status, source
    return None


def _add_rows(scan: RunScan, pending: list[_PendingBag], recompute: bool) -> None:
    """One row per episode bag (relative to scan.t0_ns), with the learner fields of its update."""
    for info, events, status, source in pending:
        row = _row(info, events, status, source, scan.t0_ns, recompute)
        if row is None:
            scan.skipped.append(f"{info.path.name}: skipped: no episode events and no episode metadata")
            continue
        scan.rows.append(row)
        scan.bag_paths[row.bag] = info.path
    for row in scan.rows:
        update = scan.updates.get(row.episode)
        if update is not None and row.kind == "train":
            row.entropy, row.approx_kl, row.lr = update["entropy"], update["approx_kl"], update["lr"]


def _row(info: BagInfo, events: list[tuple[int, Any]], status: list[tuple[int, Any]], source: str,
         t0_ns: int, recompute: bool) -> EpisodeRow | None:
    start = next((m for _, m in events if m.event == EVENT_START), None)
    end = next((m for _, m in reversed(events) if m.event in (EVENT_END, EVENT_ABORT)), None)
    meta = info.custom_data
    summary = summary_of(info)
    if end is not None:  # the event itself is the most complete summary
        summary = {name: getattr(end, name) for name in (
            "steps", "episode_reward", "mae_n", "max_overshoot_pct", "entropy", "approx_kl", "lr",
            "safety_events", "wall_time_s", "sim_time_s", "end_reason")}
    first = start or end
    if first is None and "episode" not in meta and topics.FORCE.name not in info.counts:
        return None
    episode = int(first.episode) if first is not None else int(meta.get("episode", "-1") or -1)
    trajectory = str(first.trajectory) if first is not None else meta.get("trajectory", "")
    frequency = _nan(first.frequency_hz) if first is not None else _nan(meta.get("frequency_hz"))
    policy = int(first.policy_version) if first is not None else int(meta.get("policy_version", "0") or 0)
    # END decides: the trainer's START cannot know yet whether the episode will be learned from.
    decider = end or start
    learning = bool(decider.used_for_learning) if decider is not None else meta.get("used_for_learning") == "true"
    start_ns = next((s for s, m in events if m.event == EVENT_START), info.start_ns)
    transitions, previous = 0, None
    for _, msg in status:
        if msg.state not in ARMED_STATES and msg.state != previous:
            transitions += 1
        previous = msg.state
    row = EpisodeRow(
        episode=episode, bag=info.path.name, kind="train" if learning else "eval", trajectory=trajectory,
        frequency_hz=frequency, source=source, policy_version=policy, start_min=(start_ns - t0_ns) / 60e9,
        steps=int(summary.get("steps", 0) or 0), reward=_nan(summary.get("episode_reward")),
        mae_n=_nan(summary.get("mae_n")), overshoot_pct=_nan(summary.get("max_overshoot_pct")),
        safety_events=int(summary.get("safety_events", 0) or 0), safety_transitions=transitions,
        end=EVENT_NAMES.get(int(end.event), "") if end is not None else meta.get("closed_by", "no END"),
        end_reason=str(summary.get("end_reason", "")), entropy=_nan(summary.get("entropy")),
        approx_kl=_nan(summary.get("approx_kl")), lr=_nan(summary.get("lr")),
        wall_time_s=_nan(summary.get("wall_time_s")), sim_time_s=_nan(summary.get("sim_time_s")),
        recomputed=False,
    )
    if recompute or end is None or row.steps == 0:
        try:
            ep = load_episode(info.path)
        except BagError:
            return row
        row.reward, row.mae_n, row.overshoot_pct = tracking_metrics(ep)
        row.steps = ep.n_ticks
        row.recomputed = True
        if not row.source:
            row.source = ep.source
    return row


# ---- the table ---------------------------------------------------------------------------------

TABLE_COLUMNS = ("episode", "kind", "trajectory", "source", "policy_version", "start_min", "steps", "reward",
                 "mae_n", "overshoot_pct", "safety_events", "safety_transitions", "end", "entropy",
                 "approx_kl", "lr")


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e6):
            return f"{value:.3g}"
        return f"{value:.4g}"
    return str(value)


def write_csv(rows: Sequence[EpisodeRow], path: Path) -> None:
    """Every field of every row (NaN as empty)."""
    names = [f.name for f in fields(EpisodeRow)]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        for row in rows:
            values = asdict(row)
            writer.writerow(["" if isinstance(values[n], float) and math.isnan(values[n]) else values[n]
                             for n in names])


def markdown_table(rows: Sequence[EpisodeRow], columns: Sequence[str] = TABLE_COLUMNS) -> str:
    """The metrics as a markdown table."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        values = asdict(row)
        lines.append("| " + " | ".join(_fmt(values[c]) for c in columns) + " |")
    return "\n".join(lines) + "\n"


# ---- plots --------------------------------------------------------------------------------------


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # files only; no display on a test stand's PC
    import matplotlib.pyplot as plt

    return plt


def plot_learning_curve(rows: Sequence[EpisodeRow], out: Path) -> str:
    """Reward, MAE, entropy, KL and lr vs episode from the END summaries; returns "" or why skipped."""
    train = [r for r in rows if r.kind == "train" and not math.isnan(r.reward) and not r.recomputed]
    if not train:
        return "learning curve skipped: no training episode with an END summary in the bags"
    plt = _pyplot()
    metrics = (("reward", "episode reward"), ("mae_n", "MAE [N]"), ("entropy", "entropy"),
               ("approx_kl", "approx. KL"), ("lr", "learning rate"))
    fig, axes = plt.subplots(len(metrics), 1, figsize=(8, 11), sharex=True)
    x = np.array([r.episode for r in train])
    for ax, (name, label) in zip(axes, metrics, strict=True):
        y = np.array([getattr(r, name) for r in train], dtype=float)
        ax.plot(x, y, ".", ms=3, alpha=0.6)
        if len(y) >= 10:
            window = max(5, len(y) // 20)
            kernel = np.ones(window) / window
            ax.plot(x[window - 1:], np.convolve(y, kernel, mode="valid"), "-", lw=1.5,
                    label=f"mean of {window}")
            ax.legend(loc="best", fontsize=8)
        if name == "approx_kl":
            ax.axhline(KL_WARN, color="tab:red", ls="--", lw=1)
        if name == "lr" and np.all(y[np.isfinite(y)] > 0):
            ax.set_yscale("log")
        if not np.any(np.isfinite(y) & (y != 0)):
            ax.text(0.5, 0.5, "not reported", transform=ax.transAxes, ha="center", va="center", color="gray")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("episode")
    fig.suptitle(f"Learning curve ({len(train)} training episodes)")
    return _save(plt, fig, out)


def _pick_spread(rows: Sequence[EpisodeRow], n: int) -> list[EpisodeRow]:
    if len(rows) <= n:
        return list(rows)
    idx = np.unique(np.linspace(0, len(rows) - 1, n).round().astype(int))
    return [rows[i] for i in idx]


def _load(scan: RunScan, row: EpisodeRow) -> RecordedEpisode | None:
    """The episode's ticks (read once), or None if it has no force and desired force to plot."""
    if row.bag not in scan.loaded:
        try:
            ep: RecordedEpisode | None = load_episode(scan.bag_paths[row.bag])
        except BagError:
            ep = None
        if ep is not None and not (ep.n_ticks and np.any(np.isfinite(ep.ticks["desired_force_n"]))):
            ep = None
        scan.loaded[row.bag] = ep
    return scan.loaded[row.bag]


def plot_sine_tracking(scan: RunScan, out: Path, sine_hz: float = 0.1, tolerance_hz: float = 0.01,
                       count: int = 4) -> str:
    """F_d and F of the ~sine_hz sine episodes at several training times; returns "" or why skipped."""
    candidates = [r for r in scan.rows if r.trajectory.startswith("sine")
                  and abs(r.frequency_hz - sine_hz) <= tolerance_hz and r.source in ("AGENT", "")]
    if not candidates:
        return (f"sine tracking skipped: no AGENT episode with a sine of {sine_hz:g} +- {tolerance_hz:g} Hz "
                "(record an evaluation episode at that frequency, or widen --sine-tolerance-hz)")
    loaded = [(r, ep) for r in _pick_spread(candidates, count) if (ep := _load(scan, r)) is not None]
    if not loaded:
        return "sine tracking skipped: the matching bags hold no force or desired force samples"
    plt = _pyplot()
    fig, axes = plt.subplots(len(loaded), 1, figsize=(9, 2.4 * len(loaded) + 0.6), sharex=True, squeeze=False)
    for ax, (row, ep) in zip(axes[:, 0], loaded, strict=True):
        t = ep.t_s()
        ax.plot(t, ep.ticks["force_n"], "tab:blue", lw=0.8, label="F")
        ax.plot(t, ep.ticks["desired_force_n"], "k--", lw=1.2, label="F_d", zorder=3)
        ax.set_ylabel("force [N]")
        ax.set_title(f"episode {row.episode} after {row.start_min:.0f} min: {row.trajectory}, "
                     f"MAE {row.mae_n:.1f} N, overshoot {row.overshoot_pct:.0f} %", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time in episode [s]")
    fig.suptitle(f"Tracking a {sine_hz:g} Hz sinusoid during training")
    return _save(plt, fig, out)


def chirp_frequency_hz(trajectory: str, t_s: np.ndarray, duration_s: float) -> np.ndarray:
    """Instantaneous frequency of a linear chirp at times t_s."""
    return np.asarray(trajectory_from_label(trajectory, max(duration_s, 1e-9)).frequency_at_hz(t_s))


def _latest_chirps(scan: RunScan) -> dict[str, tuple[EpisodeRow, RecordedEpisode]]:
    chirps: dict[str, tuple[EpisodeRow, RecordedEpisode]] = {}
    for row in reversed(scan.rows):
        if not row.trajectory.startswith("chirp"):
            continue
        label = "PPO" if row.source in ("AGENT", "") else row.source
        if label in chirps:
            continue
        ep = _load(scan, row)
        if ep is not None:
            chirps[label] = (row, ep)
    return chirps


def plot_chirp(scan: RunScan, out: Path, log: Any = print) -> str:
    """The chirp with PPO and PID: forces and absolute error over the chirp; returns "" or why skipped."""
    chirps = _latest_chirps(scan)
    if not chirps:
        return "chirp plot skipped: no bag whose EpisodeEvent.trajectory starts with 'chirp'"
    for label in ("PPO", "PID"):
        if label not in chirps:
            log(f"chirp plot: no {label} chirp bag; plotting {', '.join(sorted(chirps))} only")
    plt = _pyplot()
    fig, (ax_f, ax_e) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    first = True
    for label, (row, ep) in sorted(chirps.items()):
        t = ep.t_s()
        if first:
            ax_f.plot(t, ep.ticks["desired_force_n"], "k--", lw=1.0, label="F_d", zorder=3)
            first = False
        ax_f.plot(t, ep.ticks["force_n"], lw=0.8, label=f"F, {label} (episode {row.episode})")
        error = np.abs(ep.ticks["desired_force_n"] - ep.ticks["force_n"])
        ax_e.plot(t, _smooth(error, 100), lw=1.2, label=f"|F_d - F|, {label} (1 s mean)")
    row0, ep0 = next(iter(chirps.values()))
    ax_f.set_ylabel("force [N]")
    ax_f.set_title(f"{row0.trajectory.capitalize()}: PPO vs PID")
    ax_e.set_ylabel("abs. error [N]")
    ax_e.set_xlabel("time [s]")
    try:  # a second axis in frequency: the chirp is linear in time
        duration = float(ep0.t_s()[-1])
        chirp = trajectory_from_label(row0.trajectory, duration)
        f0, f1 = chirp.start_frequency_hz, float(chirp.frequency_at_hz(duration))
        sec = ax_e.secondary_xaxis("top", functions=(lambda t: f0 + (f1 - f0) * t / duration,
                                                     lambda f: (f - f0) * duration / (f1 - f0)))
        sec.set_xlabel("instantaneous frequency [Hz]")
    except (TrajectoryError, ZeroDivisionError, IndexError):
        pass
    return _save(plt, fig, out, legend_axes=(ax_f, ax_e))


def _save(plt: Any, fig: Any, out: Path, legend_axes: Sequence[Any] = ()) -> str:
    """Grid and upper-left legend on legend_axes, then write the PNG; "" (nothing skipped)."""
    for ax in legend_axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return ""


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) < window:
        return x
    ok = np.isfinite(x)
    num = np.convolve(np.where(ok, x, 0.0), np.ones(window), mode="same")
    den = np.convolve(ok.astype(float), np.ones(window), mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def plot_error_vs_frequency(scan: RunScan, out: Path, bin_hz: float = 0.01) -> str:
    """Absolute error vs frequency: binned over the chirps, and MAE of sine episodes; "" or why skipped."""
    chirps = _latest_chirps(scan)
    sines = [r for r in scan.rows if r.trajectory.startswith("sine") and math.isfinite(r.mae_n)
             and math.isfinite(r.frequency_hz)]
    if not chirps and not sines:
        return "error vs frequency skipped: no chirp bags and no sine episodes with an MAE"
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    for label, (row, ep) in sorted(chirps.items()):
        t = ep.t_s()
        freq = chirp_frequency_hz(row.trajectory, t, float(t[-1]) if len(t) else 1.0)
        error = np.abs(ep.ticks["desired_force_n"] - ep.ticks["force_n"])
        edges = np.arange(freq.min(), freq.max() + bin_hz, bin_hz)
        which = np.digitize(freq, edges)
        centers, means = [], []
        for k in range(1, len(edges)):
            sel = (which == k) & np.isfinite(error)
            if np.any(sel):
                centers.append(0.5 * (edges[k - 1] + edges[k]))
                means.append(float(np.mean(error[sel])))
        ax.plot(centers, means, "-o", ms=3, label=f"chirp, {label} (mean |e| per {bin_hz:g} Hz)")
    if sines:
        for source in sorted({r.source or "AGENT" for r in sines}):
            sel = [r for r in sines if (r.source or "AGENT") == source]
            label = "PPO" if source == "AGENT" else source
            ax.scatter([r.frequency_hz for r in sel], [r.mae_n for r in sel], s=10,
                       c=[r.start_min for r in sel], cmap="viridis", alpha=0.7,
                       marker="o" if source == "AGENT" else "x", label=f"sine episodes, {label} (MAE)")
        if any((r.source or "AGENT") == "AGENT" for r in sines):
            cbar = fig.colorbar(ax.collections[0], ax=ax)
            cbar.set_label("training time [min]")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("absolute force error [N]")
    ax.set_title("Absolute error vs frequency")
    return _save(plt, fig, out, legend_axes=(ax,))


def plot_safety_timeline(scan: RunScan, out: Path) -> str:
    """The safety supervisor's state over the run, with pauses, aborts and episodes; "" or why skipped."""
    if not scan.safety:
        return "safety timeline skipped: no /safety/status messages in the bags"
    names = _safety_state_names()
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(11, 3.8))
    t0 = scan.t0_ns or scan.safety[0][0]
    stamps = np.array([s for s, _, _ in scan.safety], dtype=np.int64)
    states = np.array([st for _, st, _ in scan.safety])
    # Hold the last state to the end of the run; mark each entry into a non-ARMED state, so that
    # a 10 ms boundary visit is visible on a night-long axis.
    end_ns = max(scan.end_ns, int(stamps[-1]))
    t_min = (np.r_[stamps, end_ns] - t0) / 60e9
    ax.step(t_min, np.r_[states, states[-1]], where="post", color="tab:blue", lw=1)
    entry = (states != np.r_[-1, states[:-1]]) & ~np.isin(states, ARMED_STATES)
    ax.plot(t_min[:-1][entry], states[entry], "o", ms=4, color="tab:red", ls="")
    starts = {ep: s for s, ev, ep in scan.events if ev == EVENT_START}
    for s, ev, ep in scan.events:
        if ev in (EVENT_END, EVENT_ABORT) and ep in starts:
            ax.axvspan((starts[ep] - t0) / 60e9, (s - t0) / 60e9, color="0.92", lw=0)
    markers = {EVENT_PAUSE: ("v", "tab:orange", "PAUSE"), EVENT_RESUME: ("^", "tab:green", "RESUME"),
               EVENT_ABORT: ("x", "tab:red", "ABORT")}
    for ev, (marker, color, label) in markers.items():
        xs = [(s - t0) / 60e9 for s, e, _ in scan.events if e == ev]
        if xs:
            ax.plot(xs, [max(names) + 0.5] * len(xs), marker, color=color, ls="",
                    label=f"{label} ({len(xs)})")
    ax.set_yticks(sorted(names), [names[k] for k in sorted(names)])
    ax.set_ylim(min(names) - 0.5, max(names) + 1)
    ax.set_xlabel("run time [min] (grey: episodes)")
    entries = {names.get(int(k), str(k)): int(np.sum((states == k) & (np.r_[-1, states[:-1]] != k)))
               for k in np.unique(states) if k not in ARMED_STATES}
    counted = ", ".join(f"{k} x{v}" for k, v in entries.items()) or "none"
    ax.set_title(f"Safety supervisor state (entries: {counted})")
    ax.grid(alpha=0.3, axis="x")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower right", fontsize=8)
    return _save(plt, fig, out)


# ---- the report ------------------------------------------------------------------------------


@dataclass
class Report:
    """What analyze wrote and what it left out."""

    out_dir: Path
    rows: list[EpisodeRow]
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _summary_lines(rows: Sequence[EpisodeRow]) -> list[str]:
    train = [r for r in rows if r.kind == "train" and math.isfinite(r.reward)]
    lines = [f"- episodes: {len(rows)} ({len(train)} training, {len(rows) - len(train)} evaluation or "
             "without summary)"]
    if len(train) >= 2:
        k = max(1, min(10, len(train) // 4))
        first, last = train[:k], train[-k:]
        r0, r1 = np.mean([r.reward for r in first]), np.mean([r.reward for r in last])
        m0, m1 = np.nanmean([r.mae_n for r in first]), np.nanmean([r.mae_n for r in last])
        lines.append(f"- mean episode reward, first {k} vs last {k} training episodes: {r0:.2f} -> {r1:.2f} "
                     f"({r1 - r0:+.2f}); MAE {m0:.1f} N -> {m1:.1f} N")
        kl = [r for r in train if math.isfinite(r.approx_kl) and r.approx_kl > KL_WARN]
        lines.append(f"- episodes with KL above {KL_WARN}: {len(kl)}")
    lines.append(f"- safety interventions (END summaries): {sum(r.safety_events for r in rows)}; "
                 f"episodes ended by ABORT: {sum(1 for r in rows if r.end == 'ABORT')}")
    return lines


def analyze(paths: Sequence[Path | str], out_dir: Path, *, sine_hz: float = 0.1,
            sine_tolerance_hz: float = 0.01, tracking_count: int = 4, recompute: bool = False,
            log: Any = print) -> Report:
    """Write metrics.csv, metrics.md, the plots and report.md into out_dir.

    Raises:
        AnalyzeError: no readable bags.
    """
    scan = scan_run(paths, recompute=recompute, log=log)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = Report(out_dir=out_dir, rows=scan.rows, notes=list(scan.skipped))
    write_csv(scan.rows, out_dir / "metrics.csv")
    (out_dir / "metrics.md").write_text(markdown_table(scan.rows))
    report.files += [out_dir / "metrics.csv", out_dir / "metrics.md"]
    plots = (
        ("learning_curve.png", "Learning curve", lambda p: plot_learning_curve(scan.rows, p)),
        ("tracking_sine.png", f"Tracking the {sine_hz:g} Hz sinusoid",
         lambda p: plot_sine_tracking(scan, p, sine_hz, sine_tolerance_hz, tracking_count)),
        ("chirp_ppo_vs_pid.png", "Chirp: PPO vs PID", lambda p: plot_chirp(scan, p, log)),
        ("error_vs_frequency.png", "Absolute error vs frequency", lambda p: plot_error_vs_frequency(scan, p)),
        ("safety_timeline.png", "Safety events", lambda p: plot_safety_timeline(scan, p)),
    )
    sections: list[str] = []
    for name, title, make in plots:
        path = out_dir / name
        try:
            why = make(path)
        except Exception as exc:  # one broken plot must not cost the rest of the report
            why = f"{title.lower()} failed: {type(exc).__name__}: {exc}"
        if why:
            log(why)
            report.notes.append(why)
            sections.append(f"## {title}\n\n_{why}_\n")
        else:
            report.files.append(path)
            sections.append(f"## {title}\n\n![{title}]({name})\n")
    text = ["# Run report", "", f"From {len(find_bag_dirs(paths))} bags under "
            + ", ".join(f"`{p}`" for p in paths) + ".", "", *_summary_lines(scan.rows), "", *sections,
            "## Episodes", "", f"{len(scan.rows)} episodes; all fields in [metrics.csv](metrics.csv).", "",
            markdown_table(scan.rows)]
    if report.notes:
        text += ["## Left out", "", *[f"- {n}" for n in report.notes], ""]
    (out_dir / "report.md").write_text("\n".join(text))
    report.files.append(out_dir / "report.md")
    return report


def main(argv: list[str] | None = None) -> int:
    """Console entry point: `ros2 run sea_data analyze RUN_OR_BAGS [--out DIR]`."""
    parser = argparse.ArgumentParser(
        prog="analyze", description="Per-episode metrics and the paper's plots from episode bags alone.")
    parser.add_argument("paths", nargs="+", type=Path, metavar="RUN_OR_BAGS",
                        help="run folder (with bags/), a folder of bags, or bag folders")
    parser.add_argument("--out", type=Path, default=None,
                        help="report folder (default: RUN/report for one run folder, else ./report)")
    parser.add_argument("--sine-hz", type=float, default=0.1, help="frequency of the tracking plot [Hz]")
    parser.add_argument("--sine-tolerance-hz", type=float, default=0.01,
                        help="episodes within this of --sine-hz count as that sine [Hz]")
    parser.add_argument("--tracking-count", type=int, default=4, help="episodes in the tracking plot")
    parser.add_argument("--recompute", action="store_true",
                        help="compute reward/MAE/overshoot from every bag's ticks (slow) instead of the "
                        "END summaries")
    args = parser.parse_args(_strip_ros_args(list(sys.argv[1:] if argv is None else argv)))
    if args.out is None:
        only = args.paths[0] if len(args.paths) == 1 else None
        args.out = only / "report" if only is not None and (only / "bags").is_dir() else Path("report")
    try:
        report = analyze(args.paths, args.out, sine_hz=args.sine_hz,
                         sine_tolerance_hz=args.sine_tolerance_hz, tracking_count=args.tracking_count,
                         recompute=args.recompute)
    except AnalyzeError as exc:
        print(f"analyze: {exc}", file=sys.stderr)
        return 2
    for path in report.files:
        print(f"wrote {path}")
    print(f"{len(report.rows)} episodes; {len(report.notes)} notes (see {report.out_dir / 'report.md'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
