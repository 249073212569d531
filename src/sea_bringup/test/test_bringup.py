"""Bring-up: the plan of each mode, then the supervisor with real processes (scripted and real nodes)."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil
import pytest

from sea_bringup import bringup
from sea_bringup.bringup import BringupError, plan_graph
from sea_common.packages import PackageError

WORKSPACE = Path(__file__).resolve().parents[3]
CONFIG_FILES = ["sim.yaml", "driver.yaml", "safety.yaml", "agent.yaml", "recorder.yaml"]


# ---- the plan (plain) --------------------------------------------------------------------------


@pytest.fixture
def config_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "config"
    folder.mkdir()
    for name in CONFIG_FILES:
        (folder / name).write_text(f"# {name}\n")
    return folder


def fake_resolve(package: str, executable: str) -> Path:
    return Path(f"/opt/fake/{package}/lib/{executable}")


def argv_of(plan: bringup.GraphPlan, name: str) -> list[str]:
    return next(n.argv for n in plan.nodes if n.name == name)


def test_stand_in_simulated_time(config_dir: Path) -> None:
    plan = plan_graph("stand", config_dir=config_dir, resolve=fake_resolve)
    assert [n.name for n in plan.nodes] == ["sea_safety", "sea_driver", "sea_sim"]
    assert all(n.motor_path for n in plan.nodes)
    assert argv_of(plan, "sea_sim") == [
        "/opt/fake/sea_sim/lib/sim", "--ros-args", "--params-file", str(config_dir / "sim.yaml"),
        "-p", "use_sim_time:=true", "-p", "clock_mode:=lockstep"]
    assert argv_of(plan, "sea_driver")[:4] == [
        "/opt/fake/sea_driver/lib/driver", "--ros-args", "--params-file", str(config_dir / "driver.yaml")]
    assert "use_sim_time:=true" in argv_of(plan, "sea_safety")
    assert "simulated time" in plan.description


def test_train_adds_trainer_and_recorder_and_passes_trainer_args(config_dir: Path) -> None:
    plan = plan_graph("train", trainer_args=["--episodes", "2", "--run-dir", "/tmp/run"],
                      config_dir=config_dir, resolve=fake_resolve)
    assert [n.name for n in plan.nodes] == ["trainer", "recorder", "sea_safety", "sea_driver", "sea_sim"]
    trainer = next(n for n in plan.nodes if n.name == "trainer")
    recorder_rank = next(n for n in plan.nodes if n.name == "recorder").stop_rank
    assert trainer.finishes and trainer.stop_rank < recorder_rank
    assert trainer.argv[:6] == ["/opt/fake/sea_agent/lib/trainer", "--episodes", "2", "--run-dir", "/tmp/run",
                                "--ros-args"]
    assert str(config_dir / "agent.yaml") in trainer.argv
    recorder = argv_of(plan, "recorder")
    assert str(config_dir / "recorder.yaml") in recorder
    assert "run_dir:=/tmp/run" in recorder  # the bags go into the trainer's run folder
    # Stop order: trainer, recorder, then the motor path from the top down.
    ranks = [n.stop_rank for n in plan.nodes]
    assert ranks == sorted(ranks) and len(set(ranks)) == len(ranks)


def test_evaluate_runs_one_controller_with_the_recorder_and_the_sims_parameters(config_dir: Path) -> None:
    plan = plan_graph("evaluate", agent="pid", trainer_args=["--gains", "tuned", "--out", "/tmp/ev"],
                      sim_params=["seed:=7", "encoder_offset_rad:=0.1"], udp_ports=(50001, 50002),
                      config_dir=config_dir, resolve=fake_resolve)
    assert [n.name for n in plan.nodes] == ["pid", "recorder", "sea_safety", "sea_driver", "sea_sim"]
    pid = next(n for n in plan.nodes if n.name == "pid")
    assert pid.finishes and not pid.respawn
    # No parameter file: `pid --gains tuned` adds agent.yaml and pid_tuned.yaml itself.
    assert pid.argv[:5] == ["/opt/fake/sea_agent/lib/pid", "--gains", "tuned", "--out", "/tmp/ev"]
    assert "--params-file" not in pid.argv and "wait_for_recorder:=true" in pid.argv
    assert "run_dir:=/tmp/ev" in argv_of(plan, "recorder")
    sim, driver = argv_of(plan, "sea_sim"), argv_of(plan, "sea_driver")
    assert sim.index("seed:=7") > sim.index(str(config_dir / "sim.yaml"))  # over the file's values
    assert {"encoder_offset_rad:=0.1", "port:=50001", "driver_port:=50002"} <= set(sim)
    assert {"llc_port:=50001", "local_port:=50002"} <= set(driver)
    evaluate = plan_graph("evaluate", agent="evaluate", trainer_args=["--checkpoint", "c.pt"],
                          config_dir=config_dir, resolve=fake_resolve)
    assert evaluate.nodes[0].argv[0] == "/opt/fake/sea_agent/lib/evaluate"
    assert "--out" in evaluate.nodes[0].argv  # a run folder of the bring-up's choosing, for the bags too


def test_realtime_and_real_stand(config_dir: Path) -> None:
    plan = plan_graph("train", realtime=True, config_dir=config_dir, resolve=fake_resolve)
    assert "clock_mode:=realtime" in argv_of(plan, "sea_sim")
    # sea_sim keeps its file's realtime_priority (0): at 41 above the PC's nodes, 10 min of real-time
    # training had 39 STALE, the trainer's own answers 15-70 ms late at episode boundaries.
    assert not any(a.startswith("realtime_priority:=") for a in argv_of(plan, "sea_sim"))
    assert all("use_sim_time:=false" in n.argv for n in plan.nodes)
    assert "--realtime" in argv_of(plan, "trainer")

    plan = plan_graph("stand", no_sim=True, llc_host="192.168.1.50", config_dir=config_dir,
                      resolve=fake_resolve)
    assert [n.name for n in plan.nodes] == ["sea_safety", "sea_driver"]
    assert "llc_host:=192.168.1.50" in argv_of(plan, "sea_driver")
    assert all("use_sim_time:=false" in n.argv for n in plan.nodes)
    assert [a.name for a in plan.safe_state] == ["remote_shutoff"]  # no simulator switch to flip
    assert "192.168.1.50" in plan.description


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"mode": "stand", "llc_host": "10.0.0.2"}, "add --no-sim"),
    ({"mode": "stand", "trainer_args": ["--episodes", "2"]}, "unknown arguments for stand"),
    ({"mode": "fly"}, "unknown mode"),
    ({"mode": "evaluate", "agent": "trainer"}, "unknown agent"),
    ({"mode": "stand", "no_sim": True, "sim_params": ["seed:=1"]}, "need the simulator"),
])
def test_inconsistent_options_are_refused(config_dir: Path, kwargs: dict[str, Any], message: str) -> None:
    mode = kwargs.pop("mode")
    with pytest.raises(BringupError, match=message):
        plan_graph(mode, config_dir=config_dir, resolve=fake_resolve, **kwargs)


def test_missing_config_or_executable_is_refused(config_dir: Path) -> None:
    (config_dir / "recorder.yaml").unlink()
    with pytest.raises(BringupError, match=r"recorder\.yaml not found"):
        plan_graph("train", config_dir=config_dir, resolve=fake_resolve)

    def without_sim(package: str, executable: str) -> Path:
        if package == "sea_sim":
            raise PackageError("Package 'sea_sim' not found")
        return fake_resolve(package, executable)

    with pytest.raises(BringupError, match=r"sea_sim: Package 'sea_sim' not found.*bootstrap"):
        plan_graph("stand", config_dir=config_dir, resolve=without_sim)
    real_stand = plan_graph("stand", no_sim=True, config_dir=config_dir, resolve=without_sim)
    assert [n.name for n in real_stand.nodes] == ["sea_safety", "sea_driver"]


def test_command_line_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert bringup.main(["stand", "--llc-host", "10.0.0.2"]) == bringup.EXIT_USAGE
    assert "--no-sim" in capsys.readouterr().err
    args, rest = bringup.parse_args(["train", "--episodes", "2", "--realtime", "--resume", "runs/x"])
    assert args.realtime and rest == ["--episodes", "2", "--resume", "runs/x"]


def test_safe_state_actions_apply_by_what_died_and_what_is_alive(config_dir: Path) -> None:
    plan = plan_graph("train", config_dir=config_dir, resolve=fake_resolve)
    actions = {a.name: a for a in plan.safe_state}
    everyone = {"trainer", "recorder", "sea_safety", "sea_driver", "sea_sim"}
    assert actions["remote_shutoff"].applies("trainer", everyone - {"trainer"})
    assert not actions["remote_shutoff"].applies("sea_safety", everyone - {"sea_safety"})
    assert actions["estop_switch"].applies("sea_safety", everyone - {"sea_safety"})
    assert actions["estop_switch"].applies("sea_driver", everyone - {"sea_driver"})
    assert not actions["estop_switch"].applies("trainer", everyone - {"trainer"})
    assert not actions["estop_switch"].applies("sea_driver", {"trainer"})
    assert actions["remote_shutoff"].argv[-4:] == ["/remote_shutoff", "std_srvs/srv/Trigger", "--timeout",
                                                   str(bringup.SAFE_STATE_TIMEOUT_S - 2)]


# ---- the supervisor with real processes --------------------------------------------------------

CHILD = r'''
import os, signal, subprocess, sys, time
from pathlib import Path

name, mode, *args = sys.argv[1:]
stop = False

def on_sigint(signum, frame):
    global stop
    stop = True

if mode == "stubborn":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if "ignore-term" in args:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
else:
    signal.signal(signal.SIGINT, on_sigint)
if mode == "grandchild":
    # A helper process of the node's own, in its process group; it never exits by itself.
    subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], stdout=subprocess.DEVNULL)
print(f"{name} warming up", file=sys.stderr, flush=True)
print(f"[{name}] prefixed by the node itself", flush=True)
print(f"{name} ready", flush=True)
while not stop:
    if mode == "chatty":
        print(f"{name} says " + "x" * 200, flush=True)
        continue
    if mode in ("die_on_file", "finish_on_file") and Path(args[0]).exists():
        print(f"{name} leaving", flush=True)
        sys.exit(int(args[1]) if mode == "die_on_file" else 0)
    time.sleep(0.02)
print(f"{name} finalized", flush=True)  # as the trainer checkpoints and the recorder closes its bag
'''

FAKE_SAFETY = r'''
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from std_srvs.srv import Trigger

rclpy.init()
node = rclpy.create_node("sea_safety")

def on_shutoff(request, response):
    print("SHUTOFF REQUESTED", flush=True)
    response.success, response.message = True, "latched"
    return response

node.create_service(Trigger, "/remote_shutoff", on_shutoff)
print("sea_safety ready", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
print("sea_safety finalized", flush=True)
'''

DRIVER = r'''
import json, sys
from sea_bringup.bringup import GraphPlan, NodeSpec, SafeStateAction, GraphLauncher
from sea_bringup.respawn import RespawnPolicy

spec = json.loads(open(sys.argv[1]).read())
plan = GraphPlan(spec["description"], [NodeSpec(**n) for n in spec["nodes"]],
                 [SafeStateAction(**{**a, "needs_alive": tuple(a.get("needs_alive", ())),
                                     "on_death_of": tuple(a.get("on_death_of", ()))})
                  for a in spec.get("safe_state", [])])
plan.run_dir = spec.get("run_dir")
policy = RespawnPolicy(**spec.get("respawn", {}))
sys.exit(GraphLauncher(plan, sigterm_grace_s=spec.get("sigterm_grace_s", 3.0), respawn=policy).run())
'''


class Supervised:
    """A bring-up process (scripted plan or the real command), its output collected line by line."""

    def __init__(self, argv: list[str], cwd: Path | None = None) -> None:
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     cwd=cwd)
        self.lines: list[str] = []
        self._new: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.tree: dict[int, psutil.Process] = {}

    def _read(self) -> None:
        assert self.proc.stdout is not None
        with contextlib.suppress(ValueError):  # the test closed the pipe on purpose
            for line in self.proc.stdout:
                self.lines.append(line.rstrip("\n"))
                self._new.put(line)

    def wait_line(self, pattern: str, timeout_s: float = 60.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if re.search(pattern, line):
                    return line
            with contextlib.suppress(queue.Empty):
                self._new.get(timeout=0.1)
        recent = "\n".join(self.lines[-40:])
        pytest.fail(f"no output line matching {pattern!r} within {timeout_s} s:\n{recent}")

    def snapshot_tree(self) -> dict[int, psutil.Process]:
        """Every process below the bring-up now (children, their helpers, service calls)."""
        for process in psutil.Process(self.proc.pid).children(recursive=True):
            self.tree[process.pid] = process
        return self.tree

    def wait(self, timeout_s: float = 90.0) -> int:
        code = self.proc.wait(timeout_s)
        self._reader.join(10)
        return code

    def index(self, pattern: str) -> int:
        return next(i for i, line in enumerate(self.lines) if re.search(pattern, line))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def still_running(processes: dict[int, psutil.Process]) -> list[str]:
    """Processes of the tree that still run (zombies waiting for init do not count)."""
    left = []
    for process in processes.values():
        try:
            if process.is_running() and process.status() != psutil.STATUS_ZOMBIE:
                left.append(f"{process.pid} {' '.join(process.cmdline())}")
        except psutil.NoSuchProcess:
            continue
    return left


def assert_nothing_left(supervised: Supervised, wait_for: Any) -> None:
    assert supervised.tree, "the process tree was never captured"
    wait_for(lambda: not still_running(supervised.tree), 10,
             f"every process of the bring-up to end: {still_running(supervised.tree)}")


@pytest.fixture
def scripted(tmp_path: Path) -> Any:
    """scripted(nodes, safe_state=[]) -> Supervised running a plan of scripted children."""
    child = tmp_path / "child.py"
    child.write_text(CHILD)
    (tmp_path / "fake_safety.py").write_text(FAKE_SAFETY)
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    started: list[Supervised] = []

    def start(nodes: list[dict[str, Any]], safe_state: list[dict[str, Any]] | None = None,
              sigterm_grace_s: float = 3.0, **extra: Any) -> Supervised:
        for node in nodes:
            if "argv" not in node:
                script = tmp_path / "fake_safety.py" if node.get("fake_safety") else child
                node["argv"] = [sys.executable, str(script), node["name"], *node.pop("behaviour", [])]
            node.pop("fake_safety", None)
        plan = tmp_path / f"plan{len(started)}.json"
        plan.write_text(json.dumps({"description": "scripted", "nodes": nodes, "safe_state": safe_state or [],
                                    "sigterm_grace_s": sigterm_grace_s, **extra}))
        supervised = Supervised([sys.executable, str(driver), str(plan)])
        started.append(supervised)
        return supervised

    yield start
    for supervised in started:
        supervised.kill()
        for process in still_running(supervised.tree):
            pid = int(process.split()[0])
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.graph
def test_output_is_prefixed_and_sigint_stops_all_in_order(scripted: Any, wait_for: Any) -> None:
    run = scripted([
        {"name": "trainer", "behaviour": ["serve"], "stop_rank": 0, "finishes": True},
        {"name": "recorder", "behaviour": ["serve"], "stop_rank": 1},
        {"name": "stand", "behaviour": ["grandchild"], "stop_rank": 2, "motor_path": True},
    ])
    for name in ("trainer", "recorder", "stand"):
        run.wait_line(rf"^\[{name}\] {name} ready$")
        run.wait_line(rf"^\[{name}\] {name} warming up$")  # stderr, merged and prefixed too
        run.wait_line(rf"^\[{name}\] prefixed by the node itself$")  # not twice
    wait_for(lambda: len(run.snapshot_tree()) >= 4, 10, "three nodes and the helper of one")
    run.proc.send_signal(signal.SIGINT)
    assert run.wait() == bringup.EXIT_OK, "\n".join(run.lines)
    # The trainer finalizes first, the recorder after it, the stand last.
    assert run.index(r"^\[trainer\] trainer finalized") < run.index(r"^\[recorder\] recorder finalized") \
        < run.index(r"^\[stand\] stand finalized")
    assert any("stand left processes behind" in line for line in run.lines)
    assert "stopped on request" in run.lines[-1]
    assert_nothing_left(run, wait_for)


@pytest.mark.graph
def test_a_node_that_dies_is_reported_and_the_graph_goes_safe(scripted: Any, tmp_path: Path,
                                                              wait_for: Any) -> None:
    trigger = tmp_path / "die-now"
    cli = [sys.executable, "-m", "sea_cli.ros2"]
    run = scripted([
        {"name": "trainer", "behaviour": ["serve"], "stop_rank": 0, "finishes": True},
        {"name": "sea_safety", "fake_safety": True, "stop_rank": 2, "motor_path": True},
        {"name": "sea_driver", "behaviour": ["die_on_file", str(trigger), "3"], "stop_rank": 3,
         "motor_path": True},
    ], safe_state=[
        {"name": "remote_shutoff", "needs_alive": ["sea_safety"],
         "argv": [*cli, "service", "call", "/remote_shutoff", "std_srvs/srv/Trigger", "--timeout", "20"]},
        {"name": "driver_gone", "argv": [sys.executable, "-c", "print('motor path action')"],
         "on_death_of": ["sea_driver"]},
        {"name": "safety_gone", "argv": [sys.executable, "-c", "print('must not run')"],
         "on_death_of": ["sea_safety"]},
    ])
    run.wait_line(r"^\[sea_safety\] sea_safety ready$")
    run.wait_line(r"^\[trainer\] trainer ready$")
    run.wait_line(r"^\[sea_driver\] sea_driver ready$")
    wait_for(lambda: len(run.snapshot_tree()) >= 3, 10, "three nodes")
    trigger.touch()
    run.wait_line(r"^\[bringup\] sea_driver DIED \(exit code 3\)", 30)
    run.snapshot_tree()  # the safe-state calls, while they run
    assert run.wait() == bringup.EXIT_NODE_DIED, "\n".join(run.lines)
    out = "\n".join(run.lines)
    assert "[sea_safety] SHUTOFF REQUESTED" in out
    assert "[remote_shutoff] std_srvs.srv.Trigger_Response(success=True, message='latched')" in out
    assert "[driver_gone] motor path action" in out and "must not run" not in out
    # The shutoff is served before the supervisor itself is stopped, and the trainer checkpoints.
    assert run.index(r"SHUTOFF REQUESTED") < run.index(r"stopping sea_safety")
    assert "[trainer] trainer finalized" in out and "[sea_safety] sea_safety finalized" in out
    assert "sea_driver died" in run.lines[-1] and "sea_driver=3" in run.lines[-1]
    assert_nothing_left(run, wait_for)


@pytest.mark.graph
def test_a_safe_state_call_is_cut_short_when_its_node_goes_away(scripted: Any, tmp_path: Path,
                                                                 wait_for: Any) -> None:
    first, second = tmp_path / "first", tmp_path / "second"
    hang = f"import pathlib, time; pathlib.Path({str(second)!r}).touch(); time.sleep(120)"
    run = scripted([
        {"name": "sim", "behaviour": ["die_on_file", str(second), "1"], "stop_rank": 3, "motor_path": True},
        {"name": "driver", "behaviour": ["die_on_file", str(first), "1"], "stop_rank": 2, "motor_path": True},
    ], safe_state=[{"name": "estop_switch", "argv": [sys.executable, "-c", hang], "needs_alive": ["sim"]}])
    run.wait_line(r"^\[sim\] sim ready$")
    run.wait_line(r"^\[driver\] driver ready$")
    run.snapshot_tree()
    first.touch()  # the driver dies; the call to the simulator starts, and then the simulator dies too
    run.wait_line(r"^\[bringup\] driver DIED", 30)
    run.snapshot_tree()
    assert run.wait(60) == bringup.EXIT_NODE_DIED, "\n".join(run.lines)
    run.wait_line(r"^\[bringup\] safe state: estop_switch FAILED \(sim exited meanwhile\)$", 1)
    assert_nothing_left(run, wait_for)


@pytest.mark.graph
def test_nodes_that_ignore_sigint_are_terminated_then_killed(scripted: Any, wait_for: Any) -> None:
    run = scripted([
        {"name": "deaf", "behaviour": ["stubborn"], "stop_grace_s": 1.0},
        {"name": "deafer", "behaviour": ["stubborn", "ignore-term"], "stop_grace_s": 1.0},
        {"name": "polite", "behaviour": ["serve"], "stop_rank": 1},
    ], sigterm_grace_s=1.0)
    for name in ("deaf", "deafer", "polite"):
        run.wait_line(rf"^\[{name}\] {name} ready$")
    run.snapshot_tree()
    run.proc.send_signal(signal.SIGTERM)  # SIGTERM to the bring-up: the same orderly stop
    assert run.wait(60) == bringup.EXIT_UNCLEAN, "\n".join(run.lines)
    run.wait_line(r"^\[bringup\] deaf did not stop within 1 s: SIGTERM$", 1)
    run.wait_line(r"^\[bringup\] deafer did not stop after SIGTERM: SIGKILL$", 1)
    run.wait_line(r"^\[polite\] polite finalized$", 1)
    assert_nothing_left(run, wait_for)


@pytest.mark.graph
def test_a_finished_run_stops_the_rest_cleanly(scripted: Any, tmp_path: Path, wait_for: Any) -> None:
    done = tmp_path / "budget-spent"
    run = scripted([
        {"name": "trainer", "behaviour": ["finish_on_file", str(done)], "finishes": True},
        {"name": "recorder", "behaviour": ["serve"], "stop_rank": 1},
    ])
    run.wait_line(r"^\[recorder\] recorder ready$")
    run.wait_line(r"^\[trainer\] trainer ready$")
    run.snapshot_tree()
    done.touch()
    assert run.wait() == bringup.EXIT_OK, "\n".join(run.lines)
    run.wait_line(r"^\[bringup\] trainer finished", 1)
    run.wait_line(r"^\[recorder\] recorder finalized$", 1)
    assert "run finished" in run.lines[-1]
    assert_nothing_left(run, wait_for)


@pytest.mark.graph
def test_a_closed_stdout_never_blocks_the_nodes_or_the_stop(scripted: Any, wait_for: Any) -> None:
    run = scripted([{"name": "chatty", "behaviour": ["chatty"]}, {"name": "b", "behaviour": ["serve"]}])
    run.wait_line(r"^\[chatty\] chatty says", 30)
    wait_for(lambda: len(run.snapshot_tree()) >= 2, 10, "two nodes")
    assert run.proc.stdout is not None
    run.proc.stdout.close()  # like `make train | head`: nobody reads the bring-up's output any more
    time.sleep(1.0)  # let the chatty node write far more than the pipe and the line buffer hold
    assert all(p.status() != psutil.STATUS_STOPPED for p in run.tree.values())
    run.proc.send_signal(signal.SIGINT)
    assert run.proc.wait(60) == bringup.EXIT_OK
    assert_nothing_left(run, wait_for)


@pytest.mark.graph
def test_a_killed_supervisor_takes_its_nodes_with_it(scripted: Any, wait_for: Any) -> None:
    run = scripted([{"name": "a", "behaviour": ["serve"]}, {"name": "b", "behaviour": ["serve"]}])
    run.wait_line(r"^\[a\] a ready$")
    run.wait_line(r"^\[b\] b ready$")
    run.snapshot_tree()
    run.proc.kill()  # SIGKILL: no handler runs; the nodes get SIGINT from the kernel (parent death)
    run.wait()
    assert_nothing_left(run, wait_for)


# ---- the real nodes ---------------------------------------------------------------------------


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def real_stand_config(tmp_path: Path) -> Path:
    """The workspace's config, with the driver on ports of its own (other tests may run a driver)."""
    folder = tmp_path / "config"
    folder.mkdir()
    for name in CONFIG_FILES:
        if (WORKSPACE / "config" / name).is_file():
            shutil.copy(WORKSPACE / "config" / name, folder / name)
    ports = f"    llc_port: {free_udp_port()}\n    local_port: {free_udp_port()}\n"
    (folder / "driver.yaml").write_text(f"sea_driver:\n  ros__parameters:\n{ports}")
    return folder


@pytest.mark.graph
def test_real_stand_without_simulator_starts_and_stops(real_stand_config: Path, wait_for: Any) -> None:
    run = Supervised([sys.executable, "-m", "sea_bringup", "stand", "--no-sim", "--no-console", "--config-dir",
                      str(real_stand_config)])
    try:
        run.wait_line(r"^\[sea_safety\] \[INFO\]", 60)
        run.wait_line(r"^\[sea_driver\] \[INFO\]", 60)
        wait_for(lambda: len(run.snapshot_tree()) >= 2, 10, "both nodes")
        assert not any(line.startswith("[sea_sim]") for line in run.lines)
        run.proc.send_signal(signal.SIGINT)
        assert run.wait() == bringup.EXIT_OK, "\n".join(run.lines)
        codes = dict(re.findall(r"(sea_\w+)=(-?\d+)", run.lines[-1]))
        assert set(codes) == {"sea_safety", "sea_driver"}
        assert all(int(c) in bringup.CLEAN_EXIT_CODES for c in codes.values()), run.lines[-1]
        assert_nothing_left(run, wait_for)
    finally:
        run.kill()


@pytest.mark.graph
def test_real_stand_driver_death_shuts_the_motor_off(real_stand_config: Path, wait_for: Any) -> None:
    # Without restarts (--max-restarts-per-hour 0): the safe state and the stop, as before respawn.
    run = Supervised([sys.executable, "-m", "sea_bringup", "stand", "--no-sim", "--no-console", "--config-dir",
                      str(real_stand_config), "--max-restarts-per-hour", "0"])
    try:
        run.wait_line(r"^\[sea_safety\] \[INFO\]", 60)
        run.wait_line(r"^\[sea_driver\] \[INFO\]", 60)
        tree = wait_for(lambda: len(run.snapshot_tree()) >= 2 and run.tree, 10, "both nodes")
        driver = next(p for p in tree.values() if any(a.endswith("/driver") for a in p.cmdline()))
        driver.kill()
        run.wait_line(r"^\[bringup\] sea_driver DIED \(killed by SIGKILL\)", 30)
        run.snapshot_tree()
        assert run.wait() == bringup.EXIT_NODE_DIED, "\n".join(run.lines)
        out = "\n".join(run.lines)
        # The real supervisor latched SHUTOFF before it was stopped.
        assert re.search(r"\[remote_shutoff\] std_srvs\.srv\.Trigger_Response\(success=True", out), out
        assert run.index(r"safe state: remote_shutoff done") < run.index(r"stopping sea_safety")
        assert_nothing_left(run, wait_for)
    finally:
        run.kill()


@pytest.mark.graph
def test_a_dead_node_is_restarted_within_its_budget_and_the_run_folder_says_so(scripted: Any, tmp_path: Path,
                                                                              wait_for: Any) -> None:
    trigger = tmp_path / "die-now"
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "ckpt_000002.pt").write_bytes(b"")
    run = scripted([
        {"name": "trainer", "behaviour": ["die_on_file", str(trigger), "3", "--run-dir", str(run_dir)],
         "stop_rank": 0, "finishes": True, "respawn": True, "resume_dir": str(run_dir)},
        {"name": "recorder", "behaviour": ["serve"], "stop_rank": 1, "respawn": True},
    ], run_dir=str(run_dir), respawn={"max_per_hour": 2, "first_backoff_s": 0.1})
    run.wait_line(r"^\[trainer\] trainer ready$")
    trigger.touch()  # every trainer dies at once now: two restarts, then the budget is spent
    run.wait_line(r"^\[bringup\] trainer DIED \(exit code 3\) after .*: restart #1 in 0.1 s", 30)
    run.wait_line(r"^\[bringup\] trainer DIED \(exit code 3\) after .*: restart #2 in 0.2 s", 30)
    run.wait_line(r"^\[bringup\] trainer DIED .*2 restarts within the hour already", 30)
    assert run.wait() == bringup.EXIT_NODE_DIED, "\n".join(run.lines)
    started = [line for line in run.lines if line.startswith("[bringup] trainer: ")]
    assert len(started) == 3 and "--run-dir " + str(run_dir) in started[0]
    assert all("--resume " + str(run_dir) in line and "--run-dir" not in line for line in started[1:])
    summary = json.loads((run_dir / "bringup" / "summary.json").read_text())
    assert summary["restarts"] == {"trainer": 2} and summary["aborted_episodes"] == 2
    assert summary["exit_status"] == bringup.EXIT_NODE_DIED and summary["faults"] == 3
    assert len((run_dir / "bringup" / "restarts.jsonl").read_text().splitlines()) == 3


@pytest.mark.graph
def test_real_stand_supervisor_killed_is_restarted_latched(real_stand_config: Path, ros_node: Any,
                                                           wait_for: Any) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from sea_msgs.msg import SafetyStatus

    statuses: list[Any] = []
    ros_node.create_subscription(SafetyStatus, "/safety/status", statuses.append, QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    run = Supervised([sys.executable, "-m", "sea_bringup.bringup", "stand", "--no-sim", "--config-dir",
                      str(real_stand_config)])
    try:
        run.wait_line(r"^\[sea_safety\] \[INFO\]", 60)
        wait_for(lambda: statuses, 60, "the first supervisor's status")
        assert statuses[-1].state_name == "DISARMED"  # a fresh start is not latched
        tree = wait_for(lambda: len(run.snapshot_tree()) >= 2 and run.tree, 10, "both nodes")
        safety = next(p for p in tree.values() if any(a.endswith("/supervisor") for a in p.cmdline()))
        safety.kill()
        run.wait_line(r"^\[bringup\] sea_safety DIED \(killed by SIGKILL\) after .*: restart #1 in 1 s", 30)
        latched = wait_for(lambda: next((s for s in reversed(statuses) if s.state_name == "SHUTOFF"), None), 60,
                           "the restarted supervisor's SHUTOFF")
        assert latched.reason == "supervisor restarted" and not latched.motor_enabled
        assert any("restarted:=true" in line for line in run.lines if line.startswith("[bringup] sea_safety: "))
        run.snapshot_tree()
        run.proc.send_signal(signal.SIGINT)
        assert run.wait() == bringup.EXIT_RESTARTED, "\n".join(run.lines)
        assert_nothing_left(run, wait_for)
    finally:
        run.kill()
