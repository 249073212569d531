"""Test isolation for the whole workspace: a DDS domain of its own per run, localhost only."""

import os
import random

import pytest

# Chosen before any test imports rclpy: every process a test starts inherits them,
# so two runs on one machine never see each other's topics.
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 100)))
# DDS on loopback only (config/fastdds_localhost.xml; sea_common.dds says why the range is SYSTEM_DEFAULT).
from sea_common.dds import dds_env

os.environ.update(dds_env())
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# Started from a script's background job, pytest inherits SIGINT ignored, and so would every
# process a test starts (an ignored signal survives exec): the SIGINT stops the tests send
# would do nothing. As in CI and at a terminal, SIGINT means stop.
from sea_common.spin import restore_sigint

restore_sigint()
# Hypothesis writes its example database under the test folder; keep it out of the tree.
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", "/tmp/sea-hypothesis")


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])


# ---- helpers for graph tests: real node processes, a test-side node ----------
import signal  # noqa: E402
import subprocess  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

WORKSPACE = Path(__file__).resolve().parent


def find_executable(package: str, executable: str) -> Path:
    """Path of an installed executable, as `ros2 run PACKAGE EXECUTABLE` would find it."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        candidate = Path(prefix) / "lib" / package / executable
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"{package}/{executable} not installed: run `make test` (it builds first)")


def wait_until(predicate: Callable[[], object], timeout_s: float, what: str, poll_s: float = 0.01) -> object:
    """Poll until predicate() is truthy; fail the test naming `what` on timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


class NodeProcess:
    """One node in a process of its own, output to a log file, in its own session."""

    def __init__(self, name: str, argv: list[str], log_path: Path, env: dict[str, str] | None = None):
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self._log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            argv, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env or os.environ.copy(), start_new_session=True,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def send(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT, then SIGKILL after timeout_s; returns the exit code."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def wait_for() -> Callable[..., object]:
    """wait_for(predicate, timeout_s, what): poll until truthy, else fail naming `what`."""
    return wait_until


@pytest.fixture(name="ros_executable")
def ros_executable_fixture() -> Callable[[str, str], Path]:
    """ros_executable(package, executable) -> installed path."""
    return find_executable


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """Factory: launch(package, executable, *args, params_file=..., params={...}) -> NodeProcess."""
    started: list[NodeProcess] = []

    def _launch(package: str, executable: str, *args: str, params_file: str | Path | None = None,
                params: dict[str, object] | None = None, name: str | None = None,
                env: dict[str, str] | None = None) -> NodeProcess:
        argv = [str(find_executable(package, executable)), *args]
        ros_args: list[str] = []
        if params_file is not None:
            ros_args += ["--params-file", str(params_file)]
        for key, value in (params or {}).items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            ros_args += ["-p", f"{key}:={text}"]
        if ros_args:
            argv += ["--ros-args", *ros_args]
        label = name or executable
        node = NodeProcess(label, argv, tmp_path / f"{label}-{len(started)}.log", env)
        started.append(node)
        return node

    yield _launch
    for node in reversed(started):
        node.stop()


@pytest.fixture
def ros_node() -> Iterator[object]:
    """A test-side rclpy node spinning in a background thread (own context)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f"test_probe_{os.getpid()}", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        thread.join(5)


@pytest.fixture
def tiny_pretraining(tmp_path: Path) -> Path:
    """A study folder: one 2 s episode of residual pretraining on the randomised simulator (in-process);
    its run is DIR/residual-s1."""
    import yaml

    from sea_lab.experiment import main as experiment

    spec = tmp_path / "pretrain.yaml"
    spec.write_text(yaml.safe_dump({
        "study": "tiny-pretrain", "seeds": 1, "episodes": 1, "episode_seconds": 2.0, "checkpoint_every": 1,
        "env": {"randomise": "stand"}, "base": {"ppo.train_batch_size": 150},
        "variants": {"residual": {"formulation.residual_base": "tuned-pid", "ppo.init_log_std": -1.6}}}))
    assert experiment([str(spec), "--out", str(tmp_path / "pre")]) == 0
    return tmp_path / "pre"
