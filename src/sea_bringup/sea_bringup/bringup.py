"""Bring-up of the stand, the training or the evaluation graph: one supervised process per node, and a safe stop."""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

# The plan (which nodes, the safe state) is sea_bringup.plan's; its names are this module's too.
from sea_bringup.plan import (
    MOTOR_PATH,
    SAFE_STATE_TIMEOUT_S,
    BringupError,
    GraphPlan,
    NodeSpec,
    SafeStateAction,
    params_file,
    plan_graph,
)
from sea_bringup.respawn import RespawnPolicy, RestartLedger, restart_argv
from sea_common.dds import dds_env
from sea_common.packages import CONFIG_DIR_ENV

# Exit status of the bring-up (docs/cli.md).
EXIT_OK = 0  # stopped on request, or the run finished, and every node stopped cleanly
EXIT_NODE_DIED = 1  # a node died: the graph was put in a safe state and stopped
EXIT_USAGE = 2  # bad arguments or configuration: nothing was started
EXIT_UNCLEAN = 3  # stopped, but a node had to be killed or failed while stopping
EXIT_RESTARTED = 4  # finished or stopped cleanly, after restarting dead nodes (run folder: bringup/)

SIGTERM_GRACE_S = 3.0  # after SIGINT's grace: SIGTERM, then this long until SIGKILL
# How long a node's process group may take to empty after the node exited, before SIGKILL [s].
REAP_GRACE_S = 2.0
EVENT_POLL_S = 0.1  # the longest the main thread waits without looking for a caught signal [s]
OUTPUT_QUEUE_LINES = 20000  # lines buffered when our stdout is slow; beyond that they are dropped
CLEAN_EXIT_CODES = {0, -signal.SIGINT, 128 + signal.SIGINT}

__all__ = ["CLEAN_EXIT_CODES", "EXIT_NODE_DIED", "EXIT_OK", "EXIT_RESTARTED", "EXIT_UNCLEAN", "EXIT_USAGE",
           "MOTOR_PATH", "SAFE_STATE_TIMEOUT_S", "BringupError", "GraphLauncher", "GraphPlan", "NodeSpec",
           "SafeStateAction", "main", "params_file", "plan_graph"]

# ---- supervision -------------------------------------------------------------------------------


def _parent_death_signal() -> Callable[[], None] | None:
    """A pre-exec hook that makes a child get SIGINT if the bring-up itself is killed (Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return None
    prctl = ctypes.CDLL(libc_name, use_errno=True).prctl
    pr_set_pdeathsig = 1
    parent = os.getpid()

    def hook() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGINT))
        if os.getppid() != parent:  # the launcher died before prctl took effect
            os.kill(os.getpid(), signal.SIGINT)

    return hook


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _signal_group(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


@dataclass
class _Child:
    spec: NodeSpec
    proc: subprocess.Popen[bytes]
    started_s: float
    returncode: int | None = None
    stopping: bool = False
    stop_sent_s: float = 0.0
    forced: bool = False


class PrefixedOutput:
    """Every node's output and the launcher's own, line by line with a [name] prefix, through one writer thread.

    Never blocks a node: a full queue (a paused terminal, stdout not read) drops lines and says how many;
    a closed stdout (``make train | head``) is drained on.
    """

    def __init__(self, out: IO[str]) -> None:
        self._out = out
        self._lines: queue.Queue[str | None] = queue.Queue(maxsize=OUTPUT_QUEUE_LINES)
        self._dropped = 0
        self._dropped_lock = threading.Lock()

    def say(self, text: str) -> None:
        """A line of the launcher's own, prefixed [bringup]."""
        for line in text.splitlines() or [""]:
            self.emit(f"[bringup] {line}")

    def emit(self, line: str) -> None:
        try:
            self._lines.put_nowait(line)
        except queue.Full:
            # Never block a node on our stdout (a paused terminal must not stall the 100 Hz loop).
            with self._dropped_lock:
                self._dropped += 1

    def write_lines(self) -> None:
        """The writer thread: until close()."""
        reported = 0
        broken = False
        while True:
            line = self._lines.get()
            if line is None:
                break
            if broken:
                continue  # keep draining: the nodes must never block on a closed stdout
            try:
                with self._dropped_lock:
                    dropped = self._dropped
                if dropped > reported:
                    self._out.write(f"[bringup] {dropped - reported} lines of output dropped "
                                    "(stdout not read)\n")
                    reported = dropped
                self._out.write(line + "\n")
                if self._lines.empty():
                    self._out.flush()
            except (OSError, ValueError):
                broken = True  # e.g. `make train | head`: the reader went away
        with contextlib.suppress(OSError, ValueError):
            self._out.flush()

    def read_stream(self, name: str, stream: IO[bytes]) -> None:
        """A reader thread: one node's output, prefixed [name]."""
        prefix = f"[{name}] "
        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", errors="replace").rstrip()
            # A node that prefixes its own lines (the trainer's progress line) is not prefixed twice.
            self.emit(line if line.startswith(prefix) else prefix + line)
        stream.close()

    def close(self, timeout_s: float) -> None:
        """Let the writer thread finish what is queued."""
        self._lines.put(None, timeout=timeout_s)


class GraphLauncher:
    """Starts the nodes, prefixes their output, and stops them all, safely, when one dies or on request.

    Every node runs in a process group of its own (a Ctrl-C at the terminal reaches only the
    launcher, which then stops the nodes in order) and gets SIGINT if the launcher is killed.
    Stopping: SIGINT to the node, SIGTERM then SIGKILL to its process group, and SIGKILL to
    whatever the node left behind in its group.
    """

    def __init__(self, plan: GraphPlan, out: IO[str] | None = None, env: dict[str, str] | None = None,
                 sigterm_grace_s: float = SIGTERM_GRACE_S, respawn: RespawnPolicy | None = None) -> None:
        """Args:
        plan: What to start.
        out: Where the prefixed output goes (default sys.stdout).
        env: Environment of the nodes (default os.environ).
        sigterm_grace_s: After SIGTERM, how long until SIGKILL.
        respawn: Restart budget and backoff for the nodes marked respawn (None: the default policy).
        """
        self.plan = plan
        record = Path(plan.run_dir) / "bringup" if plan.run_dir else None
        self.ledger = RestartLedger(respawn or RespawnPolicy(), record)
        self._respawn_due: dict[str, float] = {}  # node -> monotonic time of its restart
        self.output = PrefixedOutput(out or sys.stdout)
        self._env = dict(os.environ if env is None else env)
        # Line-buffered output from every node (Python and rcutils), so prefixes land on whole lines.
        self._env.update(PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="1")
        self._sigterm_grace_s = sigterm_grace_s
        self._events: queue.SimpleQueue[tuple[str, object]] = queue.SimpleQueue()
        self._children: dict[str, _Child] = {}
        self._threads: list[threading.Thread] = []
        self._signals = 0
        self._died: str | None = None
        self._shutting_down = False

    def _waiter(self, child: _Child) -> None:
        code = child.proc.wait()
        self._events.put(("exit", (child.spec.name, code)))

    def _start_thread(self, target: Callable[..., None], *args: object, name: str) -> None:
        thread = threading.Thread(target=target, args=args, daemon=True, name=name)
        thread.start()
        self._threads.append(thread)

    # -- signals --

    def _on_signal(self, signum: int, _frame: object) -> None:
        # SimpleQueue.put is reentrant: safe in a signal handler.
        self._events.put(("signal", signum))

    def _next_event(self, timeout_s: float | None) -> tuple[str, object]:
        """The next event, within ``timeout_s`` (None: no limit), or queue.Empty.

        Waited for in slices of EVENT_POLL_S: a signal that lands just as the main thread goes into its
        wait runs its Python handler only once the thread is back in Python, and a wait without a limit
        slept through it for good (1 SIGINT in 8 ignored in a test, the bring-up serving on).
        """
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while True:
            slice_s = EVENT_POLL_S if deadline is None else min(EVENT_POLL_S, max(0.0, deadline - time.monotonic()))
            try:
                return self._events.get(timeout=slice_s)
            except queue.Empty:
                if deadline is not None and time.monotonic() >= deadline:
                    raise

    def _install_signal_handlers(self) -> dict[int, object]:
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, self._on_signal)
        return previous

    # -- processes --

    def _spawn(self, spec: NodeSpec, preexec: Callable[[], None] | None) -> _Child:
        proc = subprocess.Popen(
            spec.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            env=self._env, start_new_session=True, preexec_fn=preexec,
        )
        return _Child(spec=spec, proc=proc, started_s=time.monotonic())

    def alive(self) -> set[str]:
        """Names of the nodes still running."""
        return {n for n, c in self._children.items() if c.returncode is None and c.proc.poll() is None}

    def _note_exit(self, name: str, code: int) -> None:
        child = self._children[name]
        if child.returncode is not None:
            return
        child.returncode = code
        if child.stopping:
            self.output.say(f"{name} stopped in {time.monotonic() - child.stop_sent_s:.1f} s (exit code {code})")
        if self._shutting_down and code not in CLEAN_EXIT_CODES and not child.forced:
            when = "while stopping" if child.stopping else "during the shutdown"
            self.output.say(f"{name} exited with code {code} {when}")

    # -- the run --

    def run(self) -> int:
        """Start everything, supervise, stop; returns the exit status (EXIT_*)."""
        previous = self._install_signal_handlers()
        try:
            return self._run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)  # type: ignore[arg-type]

    def _run(self) -> int:
        self._start_thread(self.output.write_lines, name="bringup-writer")
        self.output.say(f"starting {self.plan.description}: {', '.join(s.name for s in self.plan.nodes)}; "
                 "Ctrl-C stops all")
        preexec = _parent_death_signal()
        for spec in self.plan.nodes:
            self.output.say(f"{spec.name}: {' '.join(spec.argv)}")
            try:
                self._children[spec.name] = self._spawn(spec, preexec)
            except OSError as exc:
                self.output.say(f"cannot start {spec.name}: {exc}; stopping")
                self._stop_all()
                self._finish()
                return EXIT_USAGE
        for child in self._children.values():
            assert child.proc.stdout is not None
            name = child.spec.name
            self._start_thread(self.output.read_stream, name, child.proc.stdout, name=f"out-{name}")
            self._start_thread(self._waiter, child, name=f"wait-{child.spec.name}")

        self._preexec = preexec
        outcome = self._supervise()
        status = self._shutdown(outcome)
        self._finish()
        return status

    def _start_child(self, spec: NodeSpec, argv: list[str]) -> None:
        """Spawn a node again (a restart) with its output and exit watched like the first time."""
        self.output.say(f"{spec.name}: {' '.join(argv)}")
        child = self._spawn(NodeSpec(**{**spec.__dict__, "argv": argv}), self._preexec)
        child.spec = spec  # the plan's spec: the next restart is built from it again
        self._children[spec.name] = child
        assert child.proc.stdout is not None
        self._start_thread(self.output.read_stream, spec.name, child.proc.stdout, name=f"out-{spec.name}")
        self._start_thread(self._waiter, child, name=f"wait-{spec.name}")

    def _restart_or_die(self, name: str, code: int, how: str, ran_s: float) -> bool:
        """A node died: schedule its restart (True) or not (False: the run stops as before)."""
        spec = self._children[name].spec
        if not spec.respawn or self.ledger.policy.max_per_hour <= 0:
            return False
        if not self.ledger.allowed(name):
            self.output.say(f"{name} DIED ({how}) after {ran_s:.1f} s: {self.ledger.policy.max_per_hour} restarts "
                     "within the hour already, no more")
            self.ledger.note_fault(name, code, "restart budget spent")
            return False
        delay_s = self.ledger.backoff_s(name)
        # The trainer's death aborts the episode in flight: its bag is closed incomplete by the recorder
        # (the resumed trainer starts the next one) and it is not learned from.
        n = self.ledger.record(name, code, delay_s, aborted_episode=name == "trainer")
        self._respawn_due[name] = time.monotonic() + delay_s
        self.output.say(f"{name} DIED ({how}) after {ran_s:.1f} s: restart #{n} in {delay_s:g} s")
        return True

    def _supervise(self) -> str:
        """Wait until a node exits or a stop is requested; returns what happened."""
        while True:
            due = min(self._respawn_due.items(), key=lambda item: item[1]) if self._respawn_due else None
            try:
                kind, payload = self._next_event(None if due is None else due[1] - time.monotonic())
            except queue.Empty:
                if due is not None and time.monotonic() >= due[1]:
                    name = due[0]
                    del self._respawn_due[name]
                    spec = self._children[name].spec
                    resume = Path(spec.resume_dir) if spec.resume_dir else None
                    self._start_child(spec, restart_argv(spec.argv, resume_dir=resume,
                                                         restart_args=spec.restart_args))
                continue
            if kind == "signal":
                self._signals += 1
                self.output.say(f"{signal.Signals(payload).name} received: stopping all nodes")  # type: ignore[arg-type]
                return "requested"
            name, code = payload  # type: ignore[misc]
            self._note_exit(name, code)
            child = self._children[name]
            ran_s = time.monotonic() - child.started_s
            if child.spec.finishes and code == 0 and not child.spec.optional:
                self.output.say(f"{name} finished (after {ran_s:.1f} s): stopping the rest")
                return "finished"
            how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
            if child.spec.optional:  # restarted if it may be; its death never stops the graph
                if not self._restart_or_die(name, code, how, ran_s):
                    self.output.say(f"{name} exited (code {code}) after {ran_s:.1f} s: the graph goes on without it")
                continue
            if self._restart_or_die(name, code, how, ran_s):
                continue
            self._died = name
            if not child.spec.respawn or self.ledger.policy.max_per_hour <= 0:
                self.ledger.note_fault(name, code, "died: the run stops")  # (a spent budget is noted already)
            self.output.say(f"{name} DIED ({how}) after {ran_s:.1f} s: "
                     "putting the graph in a safe state and stopping it")
            return "died"

    def _safe_state(self) -> list[tuple[SafeStateAction, subprocess.Popen[bytes]]]:
        assert self._died is not None
        alive = self.alive()
        started: list[tuple[SafeStateAction, subprocess.Popen[bytes]]] = []
        for action in self.plan.safe_state:
            if not action.applies(self._died, alive):
                continue
            self.output.say(f"safe state: {action.name} ({' '.join(action.argv[3:])})")
            try:
                proc = subprocess.Popen(
                    action.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                    env=self._env, start_new_session=True)
            except OSError as exc:
                self.output.say(f"safe state: {action.name} could not start: {exc}")
                continue
            assert proc.stdout is not None
            self._start_thread(self.output.read_stream, action.name, proc.stdout, name=f"out-{action.name}")
            started.append((action, proc))
        return started

    def _wait_actions(self, actions: list[tuple[SafeStateAction, subprocess.Popen[bytes]]]) -> None:
        """Wait for the safe-state calls (bounded); one whose node went away meanwhile is cut short."""
        deadline = time.monotonic() + SAFE_STATE_TIMEOUT_S
        pending = list(actions)
        while pending:
            for action, proc in list(pending):
                code = proc.poll()
                gone = [n for n in action.needs_alive if n not in self.alive()]
                if code is None and (gone or time.monotonic() >= deadline):
                    _signal_group(proc.pid, signal.SIGKILL)
                    code = proc.wait()
                    why = f"{', '.join(gone)} exited meanwhile" if gone else f"no answer in {SAFE_STATE_TIMEOUT_S:g} s"
                    self.output.say(f"safe state: {action.name} FAILED ({why})")
                elif code is not None:
                    result = "done" if code == 0 else f"FAILED (exit code {code})"
                    self.output.say(f"safe state: {action.name} {result}")
                if code is not None:
                    pending.remove((action, proc))
            time.sleep(0.02)

    def _shutdown(self, outcome: str) -> int:
        self._shutting_down = True
        actions = self._safe_state() if outcome == "died" else []
        ranks = sorted({c.spec.stop_rank for c in self._children.values()})
        waited = not actions
        for rank in ranks:
            group = [c for c in self._children.values() if c.spec.stop_rank == rank]
            if not waited and any(c.spec.motor_path for c in group):
                # The motor path stops only after the safe-state calls it serves have returned.
                self._wait_actions(actions)
                waited = True
            self._stop(group)
        if not waited:
            self._wait_actions(actions)
        unclean = any(c.forced or (c.returncode not in CLEAN_EXIT_CODES and c.spec.name != self._died
                                   and not (c.spec.optional and not c.stopping))
                      for c in self._children.values())
        if outcome == "died":
            status, text = EXIT_NODE_DIED, f"{self._died} died"
        elif unclean:
            status, text = EXIT_UNCLEAN, "stopped, but not every node stopped cleanly"
        elif self.ledger.restarts:
            status, text = EXIT_RESTARTED, ("run finished" if outcome == "finished" else "stopped on request") + \
                " after restarts"
        else:
            status, text = EXIT_OK, "run finished" if outcome == "finished" else "stopped on request"
        summary = self.ledger.summary(status, outcome)
        if summary["faults"]:
            where = f" ({self.ledger.record_dir})" if self.ledger.record_dir else ""
            self.output.say(f"the night: {summary['restarts_total']} restart(s) {summary['restarts']}, "
                     f"{summary['aborted_episodes']} aborted episode(s), {summary['faults']} fault(s){where}")
        codes = ", ".join(f"{n}={c.returncode}" for n, c in self._children.items())
        self.output.say(f"{text}; exit codes: {codes}; bring-up exits with {status}")
        return status

    def _stop_all(self) -> None:
        for rank in sorted({c.spec.stop_rank for c in self._children.values()}):
            self._stop([c for c in self._children.values() if c.spec.stop_rank == rank])

    def _stop(self, group: list[_Child]) -> None:
        """SIGINT, then SIGTERM after each node's grace, then SIGKILL; a second Ctrl-C hurries it."""
        running = [c for c in group if c.returncode is None and c.proc.poll() is None]
        for child in group:
            if child.returncode is None and child.proc.returncode is not None:
                self._note_exit(child.spec.name, child.proc.returncode)
        if not running:
            for child in group:
                self._reap_group(child)
            return
        deadline, stage = self._send_sigint(running)
        while True:
            for child in running:
                code = child.proc.poll()
                if code is not None:
                    self._note_exit(child.spec.name, code)
            pending = [c for c in running if c.returncode is None]
            if not pending:
                break
            self._escalate(pending, deadline, stage)
            try:
                kind, payload = self._events.get(timeout=0.05)
            except queue.Empty:
                continue
            if kind == "signal":
                self._hurry(payload, pending, deadline, stage)
            else:
                name, code = payload  # type: ignore[misc]
                self._note_exit(name, code)
        for child in group:
            self._reap_group(child)

    def _send_sigint(self, running: list[_Child]) -> tuple[dict[str, float], dict[str, int]]:
        """SIGINT to each running node; per node, when to escalate and the stage reached (0: SIGINT)."""
        now = time.monotonic()
        deadline: dict[str, float] = {}
        stage: dict[str, int] = {}
        for child in running:
            child.stopping, child.stop_sent_s = True, now
            # SIGINT to the node only (as ros2 launch does): it stops its own helpers (the
            # trainer's learner process) in its own way; SIGTERM and SIGKILL go to the group.
            with contextlib.suppress(ProcessLookupError):
                os.kill(child.proc.pid, signal.SIGINT)
            stage[child.spec.name] = 0
            deadline[child.spec.name] = now + child.spec.stop_grace_s
            self.output.say(f"stopping {child.spec.name} (SIGINT; up to {child.spec.stop_grace_s:g} s)")
        return deadline, stage

    def _escalate(self, pending: list[_Child], deadline: dict[str, float], stage: dict[str, int]) -> None:
        """SIGTERM to the group of each node past its grace, SIGKILL to one past SIGTERM's (it was forced)."""
        now = time.monotonic()
        for child in pending:
            name = child.spec.name
            if now < deadline[name]:
                continue
            if stage[name] == 0:
                self.output.say(f"{name} did not stop within {child.spec.stop_grace_s:g} s: SIGTERM")
                _signal_group(child.proc.pid, signal.SIGTERM)
                stage[name], deadline[name] = 1, now + self._sigterm_grace_s
            else:
                self.output.say(f"{name} did not stop after SIGTERM: SIGKILL")
                _signal_group(child.proc.pid, signal.SIGKILL)
                stage[name], deadline[name] = 2, now + 3600.0
            child.forced = True

    def _hurry(self, signum: object, pending: list[_Child], deadline: dict[str, float],
               stage: dict[str, int]) -> None:
        """Another Ctrl-C (or SIGTERM) while stopping: a second means SIGTERM now; a third, SIGKILL now."""
        self._signals += 1
        for child in pending:
            deadline[child.spec.name] = 0.0
            if self._signals >= 3:
                stage[child.spec.name] = max(stage[child.spec.name], 1)
        self.output.say(f"{signal.Signals(signum).name} again: hurrying")  # type: ignore[arg-type]

    def _reap_group(self, child: _Child) -> None:
        """Kill what the node left behind in its process group (its own subprocesses)."""
        pgid = child.proc.pid
        # A node's own children (the trainer's learner) may still be on their way out when it exits:
        # give them a moment before calling them left behind (said at every normal finish before).
        grace_deadline = time.monotonic() + REAP_GRACE_S
        while _group_alive(pgid) and time.monotonic() < grace_deadline:
            time.sleep(0.02)
        if _group_alive(pgid):
            self.output.say(f"{child.spec.name} left processes behind: SIGKILL to its process group")
            _signal_group(pgid, signal.SIGKILL)
            deadline = time.monotonic() + 2.0
            while _group_alive(pgid) and time.monotonic() < deadline:
                time.sleep(0.01)

    def _finish(self) -> None:
        for thread in self._threads:
            if thread.name.startswith("out-"):
                thread.join(timeout=2.0)
        try:
            self.output.close(5.0)
        except queue.Full:
            return  # the writer is stuck on a blocked stdout; it is a daemon thread
        for thread in self._threads:
            if thread.name == "bringup-writer":
                thread.join(timeout=5.0)


# ---- command line --------------------------------------------------------------------------------


def parse_args(argv: Sequence[str]) -> tuple[argparse.Namespace, list[str]]:
    """Our options, and the rest (the trainer's)."""
    parser = argparse.ArgumentParser(
        prog="python -m sea_bringup", allow_abbrev=False,
        description="Bring up the stand (sea_sim, sea_driver, sea_safety), the training graph (the stand, "
                    "trainer, recorder) or the evaluation graph (the stand, pid or evaluate, recorder: it ends "
                    "with the controller's episodes), each node a supervised process; Ctrl-C stops all. "
                    "Arguments not listed here go to the trainer or the controller.")
    parser.add_argument("mode", choices=["stand", "train", "evaluate"])
    # Not --controller: that is pid's own option (--controller dob), and it goes to the node.
    parser.add_argument("--agent", choices=["pid", "evaluate"], default="pid",
                        help="evaluate: `ros2 run sea_agent pid` (default) or `evaluate` (a checkpoint)")
    parser.add_argument("--sim-param", action="append", default=[], metavar="NAME:=VALUE",
                        help="a sea_sim parameter over sim.yaml's (seed, encoder_offset_rad, plant.*); repeatable")
    parser.add_argument("--free-ports", action="store_true",
                        help="sea_sim and sea_driver on free UDP ports, not driver.yaml's (graphs side by side)")
    parser.add_argument("--realtime", action="store_true",
                        help="sea_sim paced by the wall clock; every node on the system clock")
    parser.add_argument("--no-sim", action="store_true", help="a real stand: no sea_sim, real time")
    parser.add_argument("--llc-host", default=None, metavar="HOST",
                        help="address of the real LLC for the driver (with --no-sim)")
    parser.add_argument("--max-restarts-per-hour", type=int, default=RespawnPolicy.max_per_hour, metavar="N",
                        help="restart a dead trainer, recorder, supervisor or driver at most N times an hour, "
                             "with a doubling backoff (0: a death stops the run)")
    parser.add_argument("--dds-lan", action="store_true",
                        help="DDS on every interface (a stand whose operator or LLC PC is on the LAN): anyone on "
                             "that network can then command the motor's topics; default: loopback only")
    parser.add_argument("--no-console", action="store_true", help="do not start the web console (sea_console)")
    parser.add_argument("--console-host", default="127.0.0.1", metavar="ADDR",
                        help="the console listens here (default 127.0.0.1; a phone on the LAN: 0.0.0.0 with HTTPS)")
    parser.add_argument("--console-port", type=int, default=8600, metavar="PORT", help="the console's port")
    parser.add_argument("--console-certfile", type=Path, default=None, metavar="PEM",
                        help="serve the console over HTTPS with this certificate (and --console-keyfile)")
    parser.add_argument("--console-keyfile", type=Path, default=None, metavar="PEM")
    parser.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                        help="where sim.yaml, driver.yaml, safety.yaml, agent.yaml, recorder.yaml are "
                             "(default ./config, else the installed ones)")
    return parser.parse_known_args(list(argv))


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 that nothing is bound to now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def console_options(args: argparse.Namespace) -> list[str]:
    """sea_console's options from ours (it checks them itself; it prints its URL with the token)."""
    options = ["--host", args.console_host, "--port", str(args.console_port)]
    for name in ("certfile", "keyfile"):
        path = getattr(args, f"console_{name}")
        if path is not None:
            options += [f"--{name}", str(path)]
    return options


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m sea_bringup {stand,train} [options] [trainer args...]`; returns EXIT_*."""
    args, rest = parse_args(sys.argv[1:] if argv is None else argv)
    console_args = None if args.no_console else console_options(args)
    try:
        plan = plan_graph(args.mode, realtime=args.realtime, no_sim=args.no_sim, llc_host=args.llc_host,
                          trainer_args=rest, config_dir=args.config_dir, console_args=console_args,
                          agent=args.agent, sim_params=args.sim_param,
                          udp_ports=(free_udp_port(), free_udp_port()) if args.free_ports else None)
    except BringupError as exc:
        print(f"bringup: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    # Loopback-only DDS unless the stand opts in (sea_common.dds, config/fastdds_localhost.xml).
    env = dds_env(lan=args.dds_lan)
    if args.config_dir is not None:  # the files a node looks up itself (config_file) come from there too
        env[CONFIG_DIR_ENV] = str(args.config_dir.resolve())
    return GraphLauncher(plan, env=env,
                         respawn=RespawnPolicy(max_per_hour=max(0, args.max_restarts_per_hour))).run()


if __name__ == "__main__":
    sys.exit(main())
