"""The executables that moved to sea_lab still run under their old names for one release, and say the new one."""

from __future__ import annotations

import subprocess

import pytest

from sea_common.aliases import MOVED


@pytest.mark.parametrize(("old_package", "executable"), sorted(MOVED))
def test_an_old_name_says_the_new_one_and_runs_it(old_package: str, executable: str) -> None:
    new_package, new_executable, _ = MOVED[(old_package, executable)]
    old = subprocess.run(["ros2", "run", old_package, executable, "--help"], capture_output=True, text=True,
                         timeout=120)
    new = subprocess.run(["ros2", "run", new_package, new_executable, "--help"], capture_output=True, text=True,
                         timeout=120)
    assert new.returncode == 0, new.stderr
    assert old.returncode == 0, old.stderr
    assert f"is now `ros2 run {new_package} {new_executable}`" in old.stderr
    assert old.stdout == new.stdout  # the same program, the same arguments


def test_an_old_name_passes_its_arguments_and_exit_code_on() -> None:
    proc = subprocess.run(["ros2", "run", "sea_agent", "experiment", "no-such-study"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert "no-such-study" in proc.stderr
