"""The executables that moved to sea_lab still run under their old names for one release, and say the new one."""

from __future__ import annotations

import subprocess

import pytest

from sea_common.aliases import MOVED, moved_note
from sea_common.packages import find_executable


@pytest.mark.parametrize(("old_package", "executable"), sorted(MOVED))
def test_each_old_name_is_installed_as_its_alias(old_package: str, executable: str) -> None:
    from importlib.metadata import distribution

    assert find_executable(old_package, executable).is_file()
    scripts = {e.name: e.value for e in distribution(old_package).entry_points if e.group == "console_scripts"}
    assert scripts[executable] == f"sea_common.aliases:{old_package}_{executable.replace('-', '_')}"
    new_package, new_executable, _ = MOVED[(old_package, executable)]
    assert find_executable(new_package, new_executable).is_file()
    assert f"is now `ros2 run {new_package} {new_executable}`" in moved_note(old_package, executable)


def test_an_old_name_says_the_new_one_and_runs_it_with_the_same_arguments() -> None:
    old = subprocess.run(["ros2", "run", "sea_agent", "experiment", "--help"], capture_output=True, text=True,
                         timeout=120)
    new = subprocess.run(["ros2", "run", "sea_lab", "experiment", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert old.returncode == new.returncode == 0, old.stderr + new.stderr
    assert "is now `ros2 run sea_lab experiment`" in old.stderr
    assert old.stdout == new.stdout  # the same program, the same arguments


def test_an_old_name_passes_its_exit_code_on() -> None:
    proc = subprocess.run(["ros2", "run", "sea_agent", "experiment", "no-such-study"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert "no-such-study" in proc.stderr
