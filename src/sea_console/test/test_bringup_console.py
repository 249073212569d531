"""The bring-up starts the console by default, leaves it out on --no-console, and goes on when it dies."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sea_bringup import bringup
from sea_bringup.bringup import plan_graph
from sea_common.packages import PackageError

CONFIG_FILES = ["sim.yaml", "driver.yaml", "safety.yaml", "agent.yaml", "recorder.yaml"]


@pytest.fixture
def config_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "config"
    folder.mkdir()
    for name in CONFIG_FILES:
        (folder / name).write_text(f"# {name}\n")
    return folder


def fake_resolve(package: str, executable: str) -> Path:
    return Path(f"/opt/fake/{package}/lib/{executable}")


def test_the_console_is_planned_from_the_options(config_dir: Path) -> None:
    args, rest = bringup.parse_args(["train", "--console-host", "0.0.0.0", "--console-port", "8443",
                                     "--console-certfile", "c.pem", "--console-keyfile", "k.pem",
                                     "--run-dir", "runs/x"])
    plan = plan_graph("train", config_dir=config_dir, resolve=fake_resolve, trainer_args=rest,
                      console_args=bringup.console_options(args))
    console = next(n for n in plan.nodes if n.name == "sea_console")
    assert console.argv == ["/opt/fake/sea_console/lib/console", "--host", "0.0.0.0", "--port", "8443",
                            "--certfile", "c.pem", "--keyfile", "k.pem", "--run-dir", "runs/x",
                            "--ros-args", "-p", "use_sim_time:=true"]
    assert console.optional and console.respawn and not console.motor_path and console.stop_rank == 0
    assert not any(n.optional for n in plan.nodes if n.name != "sea_console")


def test_no_console_leaves_it_out(config_dir: Path) -> None:
    args, _ = bringup.parse_args(["stand", "--no-console"])
    assert args.no_console
    plan = plan_graph("stand", config_dir=config_dir, resolve=fake_resolve, console_args=None)
    assert [n.name for n in plan.nodes] == ["sea_safety", "sea_driver", "sea_sim"]


def test_a_missing_console_says_how_to_leave_it_out(config_dir: Path) -> None:
    def without_console(package: str, executable: str) -> Path:
        if package == "sea_console":
            raise PackageError("package sea_console not found")
        return fake_resolve(package, executable)

    with pytest.raises(bringup.BringupError, match="--no-console"):
        plan_graph("stand", config_dir=config_dir, resolve=without_console, console_args=[])


def scripted_bringup(respawn: bool) -> str:
    """A bring-up script: a console that exits with code 3 beside a stand that serves until stopped.

    respawn: the console is restarted, at most once an hour.
    """
    policy = "RespawnPolicy(max_per_hour=1, first_backoff_s=0.05)" if respawn else "None"
    return textwrap.dedent(f"""
        import sys
        from sea_bringup.bringup import GraphPlan, NodeSpec, GraphLauncher
        from sea_bringup.respawn import RespawnPolicy
        serve = [sys.executable, "-c", "import signal, time; print('up', flush=True); signal.pause()"]
        die = [sys.executable, "-c", "import sys; print('console up', flush=True); sys.exit(3)"]
        plan = GraphPlan("scripted", [NodeSpec("sea_console", die, optional=True, respawn={respawn}),
                                      NodeSpec("stand", serve, stop_rank=2, motor_path=True)])
        sys.exit(GraphLauncher(plan, respawn={policy}).run())
    """)


@pytest.fixture
def scripted() -> Iterator[Callable[..., subprocess.Popen[str]]]:
    """Starts scripted bring-ups; whatever of them a failed test left running is killed at the end."""
    procs: list[subprocess.Popen[str]] = []

    def start(respawn: bool) -> subprocess.Popen[str]:
        proc = subprocess.Popen([sys.executable, "-c", scripted_bringup(respawn=respawn)], stdout=subprocess.PIPE,
                                text=True, start_new_session=True)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.graph
def test_the_console_dying_changes_nothing_on_the_stand(scripted) -> None:
    proc = scripted(respawn=False)
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:  # events, not a sleep: the stand's own line and the supervisor's report
        lines.append(line.rstrip())
        if "[stand] up" in lines and any("the graph goes on without it" in x for x in lines):
            break
    assert any("sea_console exited (code 3)" in line for line in lines), lines
    assert proc.poll() is None, "the bring-up stopped the stand when the console died"
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=30)
    assert proc.returncode == bringup.EXIT_OK, rest
    assert "DIED" not in "\n".join(lines) + rest and "stopped on request" in rest


@pytest.mark.graph
def test_a_dead_console_is_restarted_within_the_budget_and_then_left_out(scripted) -> None:
    proc = scripted(respawn=True)
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line.rstrip())
        if any("the graph goes on without it" in x for x in lines):
            break
    text = "\n".join(lines)
    assert "sea_console DIED (exit code 3)" in text and "restart #1" in text, text
    assert sum("[sea_console] console up" in x for x in lines) == 2, text  # started, restarted once
    assert proc.poll() is None, "the bring-up stopped the stand when the console died"
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=30)
    assert proc.returncode == bringup.EXIT_RESTARTED, rest
