"""node_main.run_node: the one start/spin/stop of every node, with its exit statuses, in child processes."""

import signal
import subprocess
import sys

import pytest

CHILD = """
import os
import sys
import rclpy
from rclpy.node import Node
from sea_common.node_main import run_node
from sea_common.params import ParameterError

case = sys.argv[1]


class Child(Node):
    def __init__(self):
        super().__init__("node_main_child")
        if case == "bad":
            raise ParameterError("parameter 'rate_hz': -1.0 is below the minimum 1.0 Hz")
        if case == "crash":
            raise RuntimeError("not a set-up error")
        self.declare_parameter("realtime_priority", 0)
        self.timer = self.create_timer(0.01, self.on_timer)
        self.ticks = 0

    def on_timer(self):
        self.ticks += 1
        if self.ticks == 1:
            if case == "fifo":  # the scheduling that run_node left this process in, and its privilege
                cap_eff = next(line.split()[1] for line in open("/proc/self/status") if line.startswith("CapEff:"))
                print("policy", os.sched_getscheduler(0), "fifo", os.SCHED_FIFO, "capeff", cap_eff, flush=True)
            print("spinning", flush=True)
            if case == "idle-keep":
                self.timer.cancel()  # nothing wakes the executor's wait any more but the signal
        if case == "stop" and self.ticks == 3:
            rclpy.shutdown()

    def destroy_node(self):
        print("destroyed", flush=True)
        super().destroy_node()


def close(node):
    print("context-up" if rclpy.ok() else "context-down", flush=True)
    print("closed", flush=True)


sys.exit(run_node(Child, name="child", close=close, sigint_keeps_context=case.endswith("keep")))
"""


def run(case: str, sigint: bool = False, sig: int = signal.SIGINT) -> subprocess.CompletedProcess:
    child = subprocess.Popen([sys.executable, "-c", CHILD, case], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        if sigint:
            assert child.stdout.readline().strip() == "spinning"  # type: ignore[union-attr]
            child.send_signal(sig)
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    return subprocess.CompletedProcess(child.args, child.returncode, out, err)


def test_a_set_up_error_is_one_line_and_exit_status_2() -> None:
    result = run("bad")
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip() == "child: parameter 'rate_hz': -1.0 is below the minimum 1.0 Hz"


def test_any_other_error_while_building_propagates_with_its_traceback() -> None:
    result = run("crash")
    assert result.returncode == 1 and "Traceback" in result.stderr and "not a set-up error" in result.stderr


@pytest.mark.parametrize("sigint", [False, True], ids=["rclpy.shutdown", "SIGINT"])
def test_a_stop_cleans_up_in_order_and_exits_0(sigint: bool) -> None:
    result = run("stop" if not sigint else "spin", sigint=sigint)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.split()
    assert lines[-3:] == ["context-down", "closed", "destroyed"], result.stdout
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("case", ["keep", "idle-keep"], ids=["ticking", "idle"])
def test_with_sigint_keeps_context_ctrl_c_leaves_the_context_up_for_the_clean_up(case: str) -> None:
    # "idle": no timer left, the executor's wait has nothing to wake it but the signal's wake-up byte.
    result = run(case, sigint=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split()[-3:] == ["context-up", "closed", "destroyed"], result.stdout
    assert "Traceback" not in result.stderr


def test_with_sigint_keeps_context_sigterm_still_takes_the_context_down() -> None:
    result = run("keep", sigint=True, sig=signal.SIGTERM)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split()[-3:] == ["context-down", "closed", "destroyed"], result.stdout


def test_sigusr1_dumps_every_threads_stack_and_the_node_runs_on() -> None:
    child = subprocess.Popen([sys.executable, "-c", CHILD, "spin"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "spinning"  # type: ignore[union-attr]
        child.send_signal(signal.SIGUSR1)
        # The dump: a thread header, then its frames, the spin among them (the executor's wait).
        dump = [child.stderr.readline()]  # type: ignore[union-attr]
        assert dump[0].startswith(("Thread 0x", "Current thread 0x")), dump
        while "spin_until_shutdown" not in dump[-1] and dump[-1]:
            dump.append(child.stderr.readline())  # type: ignore[union-attr]
        assert 'File "' in dump[-1], dump
        child.send_signal(signal.SIGINT)  # still running: it stops as on any Ctrl-C
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, err
    assert out.split()[-2:] == ["closed", "destroyed"], out


CAP_SYS_NICE = 23
PR_CAPBSET_DROP = 24


def _without_realtime_privilege() -> None:
    """In the child before its exec: no CAP_SYS_NICE (root gets only its bounding set's capabilities at
    exec) and no RLIMIT_RTPRIO, as a stand PC user who was never given real-time scheduling."""
    import ctypes
    import resource

    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    ctypes.CDLL(None, use_errno=True).prctl(PR_CAPBSET_DROP, CAP_SYS_NICE, 0, 0, 0)  # fails harmlessly if not root


def test_without_the_privilege_a_realtime_priority_is_a_warning_and_normal_scheduling() -> None:
    child = subprocess.Popen([sys.executable, "-c", CHILD, "fifo", "--ros-args", "-p", "realtime_priority:=40"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=_without_realtime_privilege)
    try:
        seen = child.stdout.readline().split()  # type: ignore[union-attr]
        assert child.stdout.readline().strip() == "spinning"  # type: ignore[union-attr]
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert seen[0] == "policy", seen
    policy, fifo, cap_eff = int(seen[1]), int(seen[3]), int(seen[5], 16)
    assert not cap_eff >> CAP_SYS_NICE & 1, f"the child still has CAP_SYS_NICE: {seen}"  # the premise
    assert policy != fifo, "normal scheduling"
    assert "realtime_priority" in err and "CAP_SYS_NICE" in err and "running with normal scheduling" in err, err
    assert child.returncode == 0, err
    assert out.split()[-2:] == ["closed", "destroyed"], out
    assert "Traceback" not in err
