"""Real-time training as on a stand: does the agent answer every tick while its learner runs beside it?

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_realtime_training.py --minutes 30 --json bench/results/realtime_training.json
    python bench/bench_realtime_training.py --minutes 3                       # a smoke run

What runs: the bring-up of ``make train`` in real time (``python -m sea_bringup train --realtime``:
sea_sim paced by the wall clock, driver, supervisor, trainer with its learner process, recorder),
60 s episodes, for ``--minutes`` of wall time; then Ctrl-C, as a user would. A probe node in this
process listens to the sensor topics, the agent's commands, /safety/status and /agent/episode.

It reports:
- STALE transitions of the supervisor, each with its cause: during a PPO update (between an
  episode's END and its UPDATE event), at an episode boundary (within 1 s of an END, or 1 s after a
  START: the START after a STALE is the retry of the episode it aborted), the run's
  stop (after the bench's Ctrl-C: the trainer stops answering on its way out), other;
- agent answer latency at the supervisor, as the issue defines it: its own /diagnostics ("sea_safety: agent
  answers", the tick's stamp to the command's arrival in the supervisor, since its start; p50 and p99 to
  its histogram's 50 us bins); the goal is judged on it;
- agent answer latency at the probe: the tick's stamp (the driver's arrival time of the LLC datagram) to the
  agent's command for that tick reaching the probe, p50/p99/max, while ARMED till the Ctrl-C (the
  probe runs at SCHED_FIFO 40 like the supervisor, ``--probe-priority``, with what it stored frozen
  out of the garbage collector's sight: a normal-priority probe's own queueing and collections added
  up to 45 ms), and to the command's own stamp (the agent's clock as it published);
- the supervisor's STALE counter (every STALE, however short: the probe's list can miss one);
- missed ticks: ticks of ARMED time that no agent command answered (from the first answer the probe heard:
  before it, its reader may not be matched yet), with the episode event nearest each;
- the tick period at the driver (stamps of /sea/force) p50/p99/max, over the run and while ARMED;
- the learner's update time (updates.csv) against ``--idle-update-s``, the idle-machine figure (without
  it the bench measures it first, before the graph starts: ``bench_policy.py``'s in-process update);
- the machine's steal time (CPU the hypervisor gave to other guests): once a second, with each process's
  CPU, and every 20 ms (``StealTrace``), for the latency over the ticks with none stolen around them and
  the CPU stolen around each of the slowest answers and before each STALE.

Goals (issue: real time while learning): 0 STALE for the agent's answers while training, latency p99 < 5 ms and max
< 20 ms, 0 missed ticks. Timing on a shared machine is noisy: the load average is in the results.
"""

from __future__ import annotations

import argparse
import bisect
import csv
import gc
import json
import math
import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

GOAL_P99_MS, GOAL_MAX_MS = 5.0, 20.0
# A second in which the hypervisor took this much of the machine (steal time) is told apart in the report:
# on a shared VM those seconds, not the graph's own work, held every STALE of 2026-12-24's 30-minute run.
STEAL_BUSY_PCT = 10.0
BOUNDARY_WINDOW_S = 1.0
SUPERVISOR_DIAGNOSTICS = "sea_safety: agent answers"  # its /diagnostics entry: the latency as the motor path heard it


@dataclass
class Observed:
    """What the probe saw, with arrival times (time.time(), the clock the stamps use in real time)."""

    force: dict[int, tuple[int, float]] = field(default_factory=dict)  # llc_seq -> (stamp_ns, arrival_s)
    # llc_seq -> (arrival_s, stamp_ns) of the agent's command (its stamp: the agent's clock as it published)
    agent: dict[int, tuple[float, int]] = field(default_factory=dict)
    states: list[tuple[float, int, str]] = field(default_factory=list)  # (arrival_s, state, reason)
    stale_counts: list[tuple[float, int]] = field(default_factory=list)  # (arrival_s, the supervisor's STALE count)
    events: list[tuple[float, int, int]] = field(default_factory=list)  # (arrival_s, kind, episode)
    # (arrival_s, values) of the supervisor's /diagnostics "agent answers": the latency as the motor path heard it
    supervisor: list[tuple[float, dict[str, str]]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


def start_probe(seen: Observed) -> tuple[object, object, threading.Thread]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from sea_common import topics
    from sea_common.executor import make_executor
    from sea_common.qos import EVENT_QOS
    from sea_msgs.msg import CurrentCommand, EpisodeEvent, ForceStamped, SafetyStatus

    rclpy.init()
    node = rclpy.create_node("bench_realtime_probe")
    # Deep queues: the graph's own readers keep 1 status and 10 ticks, and a probe that fell behind for a
    # moment then missed a STALE that lasted 2 ms (30 STALE in the supervisor's log, 5 seen by the probe).
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE)
    deep_latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def on_force(msg: ForceStamped) -> None:
        with seen.lock:
            seen.force[msg.llc_seq] = (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, time.time())

    def on_agent(msg: CurrentCommand) -> None:
        with seen.lock:
            seen.agent.setdefault(msg.llc_seq, (time.time(),
                                                msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec))

    def on_status(msg: SafetyStatus) -> None:
        with seen.lock:
            seen.states.append((time.time(), msg.state, msg.reason))
            seen.stale_counts.append((time.time(), msg.stale_count))

    def on_event(msg: EpisodeEvent) -> None:
        with seen.lock:
            seen.events.append((time.time(), msg.event, msg.episode))

    node.create_subscription(ForceStamped, topics.FORCE.name, on_force, deep)
    node.create_subscription(CurrentCommand, topics.AGENT_COMMAND.name, on_agent, deep)
    node.create_subscription(SafetyStatus, topics.SAFETY_STATUS.name, on_status, deep_latched)
    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == SUPERVISOR_DIAGNOSTICS:
                with seen.lock:
                    seen.supervisor.append((time.time(), {kv.key: kv.value for kv in status.values}))

    node.create_subscription(EpisodeEvent, topics.EPISODE.name, on_event, EVENT_QOS)
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.name, on_diagnostics, 50)
    executor = make_executor()  # the graph's lean executor: the probe shares the 2 cores with it
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    return node, executor, thread


class CpuSampler:
    """Once a second: the machine's steal time (the hypervisor's share, /proc/stat) and the CPU of the process
    ``root`` and all its descendants, by name (/proc/PID/stat), so that a STALE can be told apart: the graph's
    own work, or a machine that gave the graph no CPU."""

    def __init__(self, root: int, period_s: float = 1.0) -> None:
        self.root = root
        self.period_s = period_s
        self.samples: list[dict] = []  # {"t_s", "steal_pct", "cpu_pct": {name: % of one core}}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cpu-sampler", daemon=True)
        self._tick_hz = os.sysconf("SC_CLK_TCK")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    @staticmethod
    def _machine() -> tuple[int, int]:
        """(total jiffies, steal jiffies) of all CPUs."""
        values = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
        return sum(values[:8]), values[7]

    def _processes(self) -> dict[int, tuple[str, int]]:
        """pid -> (name, utime + stime in jiffies) of ``root`` and its descendants (each node is a session of
        its own: the bring-up stops it by its group)."""
        every: dict[int, tuple[int, str, int]] = {}  # pid -> (parent, name, jiffies)
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                text = (entry / "stat").read_text()
            except OSError:
                continue
            name, rest = text[text.index("(") + 1:text.rindex(")")], text[text.rindex(")") + 2:].split()
            every[int(entry.name)] = (int(rest[1]), name, int(rest[11]) + int(rest[12]))
        out, todo = {}, [self.root]
        while todo:
            pid = todo.pop()
            if pid in every and pid not in out:
                out[pid] = every[pid][1:]
                todo.extend(child for child, (parent, _, _) in every.items() if parent == pid)
        return out

    def _run(self) -> None:
        # Started in the FIFO probe: this thread itself goes back to normal scheduling (a reader of /proc).
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        total0, steal0 = self._machine()
        procs0, t0 = self._processes(), time.time()
        while not self._stop.wait(self.period_s):
            total1, steal1 = self._machine()
            procs1, t1 = self._processes(), time.time()
            cpu: dict[str, float] = {}
            for pid, (name, jiffies) in procs1.items():
                if pid in procs0:
                    cpu[name] = cpu.get(name, 0.0) + (jiffies - procs0[pid][1]) / self._tick_hz / (t1 - t0) * 100
            steal_pct = (steal1 - steal0) / (total1 - total0) * 100 if total1 > total0 else 0.0
            self.samples.append({"t_s": t1, "steal_pct": steal_pct, "cpu_pct": cpu})
            total0, steal0, procs0, t0 = total1, steal1, procs1, t1


class StealTrace:
    """Every ``period_s`` (20 ms): the machine's cumulative steal time (/proc/stat, in 10 ms units), so that each
    slow answer can be checked for stolen CPU around it. Once a second is too coarse for that: a stall of 20 ms
    is 1 % of a second, and the 10-minute run of 2026-12-24 had its worst "quiet" answer (21.3 ms) in a second
    with less than 10 % steal."""

    def __init__(self, period_s: float = 0.02) -> None:
        self.period_s = period_s
        self.times_s: list[float] = []
        self.steal_ms: list[float] = []  # cumulative, ms of CPU (all CPUs together)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="steal-trace", daemon=True)
        self._ms_per_tick = 1000.0 / os.sysconf("SC_CLK_TCK")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        # In the probe's FIFO, like its subscriptions: a normal thread would be starved by the very storms it
        # is to see (its samples spaced further apart only widen the windows, never hide steal).
        while not self._stop.wait(self.period_s):
            with open("/proc/stat", "rb") as f:
                steal = int(f.readline().split()[8])
            self.times_s.append(time.time())
            self.steal_ms.append(steal * self._ms_per_tick)

    def stolen_ms(self, t0_s: float, t1_s: float) -> float | None:
        """CPU time stolen from the machine between the last sample before ``t0_s`` and the first after
        ``t1_s`` [ms of CPU]; None where the trace does not cover both."""
        i = bisect.bisect_right(self.times_s, t0_s) - 1
        j = bisect.bisect_left(self.times_s, t1_s)
        if i < 0 or j >= len(self.times_s):
            return None
        return self.steal_ms[j] - self.steal_ms[i]


def cpu_at(samples: list[dict], t_s: float) -> dict | None:
    """The sample of the second that holds ``t_s`` (the first one ending after it)."""
    for sample in samples:
        if sample["t_s"] >= t_s:
            return sample
    return None


def armed_windows(states: list[tuple[float, int, str]], end_s: float) -> list[tuple[float, float]]:
    """(start, end) arrival times of the ARMED/BOUNDARY spans (the agent's commands reach the motor)."""
    windows, since = [], None
    for t, state, _ in states:
        active = state in (1, 2)
        if active and since is None:
            since = t
        elif not active and since is not None:
            windows.append((since, t))
            since = None
    if since is not None:
        windows.append((since, end_s))
    return windows


STOP_CAUSE = "the run's stop"
EVENT_NAMES = {0: "START", 1: "END", 2: "PAUSE", 3: "RESUME", 4: "ABORT", 5: "UPDATE"}


def nearest_event(events: list[tuple[float, int, int]], t: float) -> dict | None:
    """The episode event nearest ``t`` (arrival times): its name, episode and ``t`` minus its time."""
    if not events:
        return None
    te, kind, episode = min(events, key=lambda e: abs(e[0] - t))
    return {"event": EVENT_NAMES.get(kind, str(kind)), "episode": episode, "dt_s": t - te}


def stale_causes(states: list[tuple[float, int, str]], events: list[tuple[float, int, int]],
                 stop_s: float = float("inf")) -> list[dict]:
    """Every transition into STALE, with the reason and its cause class (after ``stop_s``, when the bench sent
    Ctrl-C: the run's stop, the trainer no longer answering on its way out)."""
    out, previous = [], None
    ends = {ep: t for t, kind, ep in events if kind == 1}
    updates = {ep: t for t, kind, ep in events if kind == 5}
    # An episode's END (kind 1) near it, before or after; a START (kind 0) only before it: the START after a
    # STALE is the retry of the episode that STALE aborted (its ABORT, kind 4, is no boundary either).
    ends_at = [t for t, kind, _ in events if kind == 1]
    starts_at = [t for t, kind, _ in events if kind == 0]
    for t, state, reason in states:
        if state == 5 and previous != 5:
            cause = "other"
            if t > stop_s:
                cause = STOP_CAUSE
            elif (any(abs(t - b) <= BOUNDARY_WINDOW_S for b in ends_at)
                  or any(0.0 <= t - b <= BOUNDARY_WINDOW_S for b in starts_at)):
                cause = "episode boundary"
            elif any(ends[ep] <= t <= updates.get(ep, float("inf")) for ep in ends):
                cause = "during an update"
            out.append({"t_s": t, "reason": reason, "cause": cause})
        previous = state
    return out


def signed_off_after(states: list[tuple[float, int, str]], stop_s: float) -> bool:
    """Whether the supervisor reported the agent's sign-off (DISARMED, "signed off") after ``stop_s``."""
    return any(t > stop_s and state == 0 and "signed off" in reason for t, state, reason in states)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def private_config(folder: Path) -> Path:
    """The installed parameter files, with UDP ports of our own: another stand on this machine may hold 47200."""
    from sea_common.packages import CONFIG_OWNERS, config_file

    folder.mkdir(parents=True)
    llc, local = free_udp_port(), free_udp_port()
    for name in CONFIG_OWNERS:
        text = config_file(name).read_text()
        if name == "sim.yaml":
            text = re.sub(r"(\n\s*port:) \d+", rf"\1 {llc}", text)
            text = re.sub(r"(\n\s*driver_port:) \d+", rf"\1 {local}", text)
        elif name == "driver.yaml":
            text = re.sub(r"(\n\s*llc_port:) \d+", rf"\1 {llc}", text)
            text = re.sub(r"(\n\s*local_port:) \d+", rf"\1 {local}", text)
        (folder / name).write_text(text)
    return folder


def percentiles_ms(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {"n": 0}
    a = np.asarray(values_s) * 1e3
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def supervisor_latency(reports: list[dict[str, str]]) -> dict[str, float]:
    """The supervisor's own figures since its start, from its newest report, and the worst window's max."""
    if not reports or int(reports[-1].get("total_ticks", "0")) == 0:
        return {"n": 0}
    last = reports[-1]
    window_max = [float(r["latency_max_ms"]) for r in reports if int(r.get("ticks", "0"))]
    return {"n": int(last["total_ticks"]), "p50": float(last["total_latency_p50_ms"]),
            "p99": float(last["total_latency_p99_ms"]), "max": float(last["total_latency_max_ms"]),
            "later_than_timeout": int(last["total_deadline_misses"]),
            "worst_window_max": max(window_max) if window_max else math.nan}


def analyse(seen: Observed, start_s: float, end_s: float, run: Path, idle_update_s: float,
            cpu: list[dict] | None = None, steal: StealTrace | None = None) -> dict[str, object]:
    with seen.lock:
        force = dict(seen.force)
        agent = dict(seen.agent)
        states = list(seen.states)
        events = list(seen.events)
        supervisor_timed = [(t, values) for t, values in seen.supervisor if t <= end_s]
    supervisor = [values for _, values in supervisor_timed]
    windows = armed_windows(states, end_s)

    def armed(t: float) -> bool:
        return any(a + 0.05 <= t <= b for a, b in windows)  # 50 ms after arming: the first answers settle

    # Each second's steal time: the seconds the hypervisor took at least STEAL_BUSY_PCT of the machine apart.
    sample_ends = [c["t_s"] for c in cpu or []]
    busy = [c["steal_pct"] >= STEAL_BUSY_PCT for c in cpu or []]

    def stolen(t: float) -> bool:
        i = bisect.bisect_left(sample_ends, t)  # the sample whose second holds t
        return i < len(busy) and busy[i]

    latencies, at_agent, quiet, missed = [], [], [], 0
    missed_at: list[tuple[float, int]] = []  # (arrival, llc_seq) of each missed tick
    steal_free: list[float] = []  # no CPU stolen from 50 ms before the tick to 20 ms after the answer
    answered: list[tuple[float, float, float]] = []  # (latency, stamp, answer arrival) [s]
    # Before the probe's reader of the agent's commands has heard one, its writer may not be matched yet
    # (discovery; a volatile topic keeps nothing for a late reader): ticks the supervisor had answered looked
    # missed here (45-47 at a start, the supervisor armed and never STALE). The STALE counter covers them.
    heard_from_s = min((a for a, _ in agent.values()), default=math.inf)
    for seq, (stamp_ns, arrival) in force.items():
        if arrival > end_s or not armed(arrival):  # after the Ctrl-C the trainer stops answering
            continue
        if arrival < heard_from_s:
            continue
        if seq in agent:
            agent_arrival_s, agent_stamp_ns = agent[seq]
            latencies.append(agent_arrival_s - stamp_ns / 1e9)
            at_agent.append((agent_stamp_ns - stamp_ns) / 1e9)
            answered.append((latencies[-1], stamp_ns / 1e9, agent_arrival_s))
            if not stolen(arrival):
                quiet.append(latencies[-1])
            if steal is not None and steal.stolen_ms(stamp_ns / 1e9 - 0.05, agent_arrival_s + 0.02) == 0.0:
                steal_free.append(latencies[-1])
        else:
            missed += 1
            missed_at.append((arrival, seq))
    slowest = [{"latency_ms": lat * 1e3, "t_s": t,
                "stolen_ms_around": steal.stolen_ms(t - 0.05, a + 0.02) if steal is not None else None}
               for lat, t, a in sorted(answered, reverse=True)[:10]]
    with seen.lock:
        counts = [n for t, n in seen.stale_counts if t <= end_s]
    stamps = np.sort(np.array([s for s, _ in force.values()], dtype=np.int64))
    periods = (np.diff(stamps) / 1e9).tolist() if stamps.size > 1 else []
    # While ARMED: the start-up (every process importing torch at once) and the stop are not the training.
    armed_stamps = np.sort(np.array([s for s, a in force.values() if a <= end_s and armed(a)], dtype=np.int64))
    armed_periods = [d for d in np.diff(armed_stamps) / 1e9 if d < 1.0] if armed_stamps.size > 1 else []
    updates: list[float] = []
    if (run / "updates.csv").is_file():
        with (run / "updates.csv").open() as f:
            updates = [float(r["update_time_s"]) for r in csv.DictReader(f) if r.get("update_time_s")]
    stale = stale_causes(states, events, end_s)
    # Where each STALE came from: the ticks of the 0.1 s before it, by their stamps. A late command stamp
    # is the agent's own lateness; a gap in the tick stamps is the LLC's (sea_sim's) or the driver's.
    ticks = sorted((stamp_ns / 1e9, seq) for seq, (stamp_ns, _) in force.items())
    tick_s = np.array([t for t, _ in ticks])
    for entry in stale:
        lo, hi = np.searchsorted(tick_s, [entry["t_s"] - 0.1, entry["t_s"]])
        window = ticks[lo:hi]
        own = [(agent[seq][1] / 1e9 - t) * 1e3 for t, seq in window if seq in agent]
        entry["ticks_before"] = len(window)
        entry["unanswered_before"] = sum(1 for _, seq in window if seq not in agent)
        entry["worst_own_latency_ms"] = max(own) if own else None
        entry["widest_tick_gap_ms"] = float(np.diff(tick_s[lo:hi]).max() * 1e3) if hi - lo > 1 else None
        if steal is not None:
            entry["stolen_ms_before"] = steal.stolen_ms(entry["t_s"] - 0.1, entry["t_s"])
        sample = cpu_at(cpu or [], entry["t_s"])
        if sample is not None:
            entry["steal_pct"] = sample["steal_pct"]
            entry["top_cpu_pct"] = dict(sorted(sample["cpu_pct"].items(), key=lambda kv: -kv[1])[:4])
    steals = [c["steal_pct"] for c in cpu or [] if start_s <= c["t_s"] <= end_s]
    return {
        "minutes": (end_s - start_s) / 60.0,
        "load_average": os.getloadavg(),
        "ticks_seen": len(force),
        "armed_s": sum(b - a for a, b in windows),
        "stale": stale,
        "stale_by_cause": {c: sum(1 for s in stale if s["cause"] == c)
                           for c in ("during an update", "episode boundary", "other", STOP_CAUSE)},
        # The goal's count: STALE while training, for the agent's answers (not a sensor gap, not the stop).
        "agent_stale": sum(1 for s in stale if s["cause"] != STOP_CAUSE and s["reason"].startswith("agent")),
        # The supervisor's own count (every STALE, however short, till the Ctrl-C), start-up's included.
        "stale_counter": (counts[-1] - counts[0]) if counts else None,
        # The trainer's way out after the Ctrl-C: signed off (DISARMED, the supervisor's zero at once), or silent.
        "signed_off_at_stop": signed_off_after(states, end_s),
        "agent_latency_ms": percentiles_ms(latencies),
        "agent_latency_at_agent_ms": percentiles_ms(at_agent),
        # The same, over the ticks of the seconds in which the hypervisor took less than STEAL_BUSY_PCT.
        "agent_latency_quiet_ms": percentiles_ms(quiet),
        "stolen_seconds": sum(busy),
        # Finer: over the ticks with no CPU stolen from 50 ms before them to 20 ms after their answer (StealTrace),
        # and the slowest answers, each with the CPU stolen around it.
        "agent_latency_steal_free_ms": percentiles_ms(steal_free),
        "slowest_answers": slowest,
        "agent_stale_in_stolen_seconds": sum(1 for s in stale if s["cause"] != STOP_CAUSE
                                             and s["reason"].startswith("agent") and stolen(s["t_s"])),
        "missed_ticks": missed,
        # Where they fell: the nearest episode event (kind, episode, seconds from it) of each of the first 20.
        "missed_detail": [{"t_s": t, "llc_seq": seq, "nearest_event": nearest_event(events, t)}
                          for t, seq in sorted(missed_at)[:20]],
        "tick_period_ms": percentiles_ms(periods),
        "tick_period_armed_ms": percentiles_ms(armed_periods),
        # The goal's latency, as the issue defines it: the tick's stamp to the agent's command at the supervisor
        # (its /diagnostics since its start, the last report before the Ctrl-C); the probe's is a second view.
        "agent_latency_at_supervisor_ms": supervisor_latency(supervisor),
        # Its report windows (1 s) with an answer of 10 ms or more: when, how slow, how many past the timeout.
        "supervisor_slow_windows": [{"t_s": t, "latency_max_ms": float(v["latency_max_ms"]),
                                     "later_than_timeout": int(v["deadline_misses"])}
                                    for t, v in supervisor_timed
                                    if int(v.get("ticks", "0")) and float(v["latency_max_ms"]) >= 10.0],
        "episodes_ended": sum(1 for _, kind, _ in events if kind == 1),
        "updates": len(updates),
        "update_time_s_median": float(np.median(updates)) if updates else None,
        "update_time_vs_idle": float(np.median(updates)) / idle_update_s if updates else None,
        # The hypervisor's share of the machine: per second, the run's median and worst.
        "steal_pct": {"median": float(np.median(steals)), "max": float(max(steals))} if steals else None,
        "cpu_samples": cpu or [],
    }


def report(r: dict) -> None:
    lat, per = r["agent_latency_ms"], r["tick_period_ms"]
    print(f"real-time training, {r['minutes']:.1f} min (load average {r['load_average'][0]:.1f}): "
          f"{r['episodes_ended']} episodes, {r['updates']} updates")
    print(f"  STALE transitions: {len(r['stale'])} ({', '.join(f'{k} {v}' for k, v in r['stale_by_cause'].items())})")
    kinds = Counter((s["cause"], s["reason"]) for s in r["stale"])
    for (cause, reason), n in kinds.most_common():
        print(f"    {n} x {cause}: {reason}")
    for entry in r["stale"]:
        print(f"    at {entry['t_s']:.2f}: {entry['ticks_before']} ticks in the 0.1 s before "
              f"({entry['unanswered_before']} unanswered), worst answer by the command's stamp "
              f"{entry['worst_own_latency_ms']} ms, widest tick gap {entry['widest_tick_gap_ms']} ms"
              + (f"; CPU stolen in the 0.1 s before: {entry['stolen_ms_before']:.0f} ms"
                 if entry.get("stolen_ms_before") is not None else "")
              + (f"; that second: steal {entry['steal_pct']:.0f} %, CPU "
                 + ", ".join(f"{k} {v:.0f} %" for k, v in entry["top_cpu_pct"].items()) if "steal_pct" in entry
                 else ""))
    print(f"  the supervisor's STALE counter rose by {r['stale_counter']} over the run")
    print(f"  the run's stop: the trainer {'signed off' if r['signed_off_at_stop'] else 'did NOT sign off'}, "
          f"{r['stale_by_cause'][STOP_CAUSE]} STALE after the Ctrl-C")
    if r.get("steal_pct"):
        print(f"  steal time (the hypervisor's share) per second: median {r['steal_pct']['median']:.1f} %, "
              f"max {r['steal_pct']['max']:.1f} %")
    if lat["n"]:
        own = r["agent_latency_at_agent_ms"]
        print(f"  agent answer latency p50/p99/max: {lat['p50']:.2f}/{lat['p99']:.2f}/{lat['max']:.2f} ms "
              f"over {lat['n']} ARMED ticks (goal p99 < {GOAL_P99_MS} ms, max < {GOAL_MAX_MS} ms); by the "
              f"command's own stamp {own['p50']:.2f}/{own['p99']:.2f}/{own['max']:.2f} ms")
    sup = r.get("agent_latency_at_supervisor_ms", {"n": 0})
    if sup["n"]:
        print(f"  at the supervisor (its /diagnostics, tick stamp to the command's arrival there, since its start): "
              f"p50/p99/max {sup['p50']:.2f}/{sup['p99']:.2f}/{sup['max']:.2f} ms over {sup['n']} answers, "
              f"{sup['later_than_timeout']} later than the agent timeout")
        for w in r.get("supervisor_slow_windows", [])[:10]:
            print(f"    the second before {w['t_s']:.2f}: max {w['latency_max_ms']:.1f} ms, "
                  f"{w['later_than_timeout']} later than the timeout")
    else:
        print("  at the supervisor: no /diagnostics report of its answers heard")
    q = r.get("agent_latency_quiet_ms", {"n": 0})
    if q["n"]:
        print(f"  in the seconds the hypervisor took < {STEAL_BUSY_PCT:.0f} % ({r['stolen_seconds']} seconds took "
              f"more): p50/p99/max {q['p50']:.2f}/{q['p99']:.2f}/{q['max']:.2f} ms over {q['n']} ticks; "
              f"{r['agent_stale_in_stolen_seconds']} of the agent's STALE fell in the others")
    free = r.get("agent_latency_steal_free_ms", {"n": 0})
    if free["n"]:
        print(f"  over the ticks with no CPU stolen from 50 ms before them to 20 ms after the answer: p50/p99/max "
              f"{free['p50']:.2f}/{free['p99']:.2f}/{free['max']:.2f} ms over {free['n']} ticks")
    for slow in r.get("slowest_answers", []):
        around = slow["stolen_ms_around"]
        print(f"    slow answer at {slow['t_s']:.2f}: {slow['latency_ms']:.1f} ms, "
              + ("CPU stolen around it: unknown" if around is None else f"CPU stolen around it: {around:.0f} ms"))
    print(f"  missed ticks: {r['missed_ticks']}")
    for m in r.get("missed_detail", [])[:10]:
        near = m["nearest_event"]
        where = f"{near['dt_s']:+.3f} s from {near['event']} of episode {near['episode']}" if near else "no event"
        print(f"    missed tick {m['llc_seq']} at {m['t_s']:.3f}: {where}")
    if per["n"]:
        print(f"  tick period at the driver p50/p99/max: {per['p50']:.2f}/{per['p99']:.2f}/{per['max']:.2f} ms")
    armed_per = r.get("tick_period_armed_ms", {"n": 0})
    if armed_per["n"]:
        print(f"    while ARMED: {armed_per['p50']:.2f}/{armed_per['p99']:.2f}/{armed_per['max']:.2f} ms")
    if r["update_time_s_median"] is not None:
        print(f"  learner update median {r['update_time_s_median']:.2f} s ({r['update_time_vs_idle']:.2f}x the "
              "idle-machine figure)")
    print(f"  STALE for the agent's answers while training: {r['agent_stale']} (goal 0)")
    # Judged where the issue puts it, at the supervisor; by the probe when the supervisor sent no report.
    goal = r.get("agent_latency_at_supervisor_ms", {"n": 0})
    if not goal["n"]:
        goal = lat
    met = (r["agent_stale"] == 0 and r["missed_ticks"] == 0 and goal["n"] and goal["p99"] < GOAL_P99_MS
           and goal["max"] < GOAL_MAX_MS)
    print(f"  goal: {'met' if met else 'NOT met'}")


def measure_idle_update_s() -> float:
    """This machine's update time per 60 s episode with nothing else running (bench_policy.py, in a process
    of its own): another machine's figure made the ratio meaningless (7.5 s on one, 2.9-3.4 s on the next)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "policy.json"
        subprocess.run([sys.executable, str(Path(__file__).with_name("bench_policy.py")), "--skip", "inference",
                        "memory", "--json", str(out)], check=True, stdout=subprocess.DEVNULL)
        idle_s = float(json.loads(out.read_text())["update"]["in_process_mean_s"])
    print(f"idle-machine update time: {idle_s:.2f} s (bench_policy.py)", flush=True)
    return idle_s


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="wall time of training [min]")
    parser.add_argument("--episode-seconds", type=float, default=60.0)
    parser.add_argument("--idle-update-s", type=float, default=None,
                        help="the update time per 60 s episode on an idle machine [s] (scaled to --episode-seconds; "
                        "default: measured first, "
                        "with bench_policy.py, while nothing else of the bench runs)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--probe-priority", type=int, default=40,
                        help="SCHED_FIFO priority of this process (the probe): the stand's nodes' 40, so that its "
                        "arrival times are the supervisor's, not a normal process's queueing; 0: normal scheduling")
    args = parser.parse_args()
    if args.minutes <= 0 or args.episode_seconds <= 0:
        parser.error("--minutes and --episode-seconds must be > 0")
    if args.idle_update_s is not None and not args.idle_update_s > 0:
        parser.error("--idle-update-s must be > 0")
    if args.idle_update_s is None:
        args.idle_update_s = measure_idle_update_s()

    # A domain of its own: a test or a second graph started meanwhile on the default domain joined this one (a
    # second agent, a second supervisor) and its STALE counted against the trainer.
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(101, 200)))
    work = Path(tempfile.mkdtemp(prefix="sea-rt-train-"))
    run = work / "run"
    config_dir = private_config(work / "config")
    episodes = int(args.minutes * 60 / args.episode_seconds) + 2
    argv = [sys.executable, "-m", "sea_bringup", "train", "--realtime", "--episodes", str(episodes),
            "--episode-seconds", str(args.episode_seconds), "--run-dir", str(run), "--config-dir", str(config_dir)]
    seen = Observed()
    node, executor, thread = start_probe(seen)
    log = (work / "bringup.log").open("wb")
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    # Only now: a child inherits SCHED_FIFO at its fork, and a bring-up started from a FIFO probe ran every node,
    # the learner and the recorder included, at FIFO 40 (the learner's update then starved the graph for seconds).
    from sea_common.realtime import RealtimeError, set_process_fifo

    try:
        set_process_fifo(args.probe_priority)
    except RealtimeError as exc:
        print(f"probe: {exc}; its arrival times are a normal process's", file=sys.stderr)
    start_s = time.time()
    sampler = CpuSampler(proc.pid)
    sampler.start()
    steal = StealTrace()  # after set_process_fifo: its thread inherits the FIFO
    steal.start()
    try:
        deadline = start_s + args.minutes * 60
        while time.time() < deadline and proc.poll() is None:
            time.sleep(1.0)
            # What the probe stored so far, out of the collector's sight: its full collections over a growing
            # record paused the probe's thread for 45 ms, and the arrival times with it.
            gc.freeze()
    finally:
        end_s = time.time()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(120)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        log.close()
    sampler.stop()
    steal.stop()
    # The idle figure is per 60 s episode; an update's Adam steps grow with the episode's steps.
    idle_s = args.idle_update_s * args.episode_seconds / 60.0
    result = analyse(seen, start_s, end_s, run, idle_s, sampler.samples, steal)
    result["bringup_exit"] = proc.returncode
    result["run_dir"] = str(run)
    report(result)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    import rclpy

    executor.shutdown()
    thread.join(5)
    node.destroy_node()
    rclpy.try_shutdown()
    print(f"  run folder {run}, bring-up log {work / 'bringup.log'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
