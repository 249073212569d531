"""Executables that moved to another package: the old name still runs, for one release, and names the new one.

Each alias replaces its process by ``python -m NEW_MODULE ARGS``: the old package does not import the new one
(the import map of test/test_layout.py stays as it is), it only needs it installed.
"""

from __future__ import annotations

import os
import sys
from typing import NoReturn

# (old package, executable) -> (new package, executable, module run with python -m)
MOVED: dict[tuple[str, str], tuple[str, str, str]] = {
    ("sea_agent", "experiment"): ("sea_lab", "experiment", "sea_lab.experiment"),
    ("sea_agent", "compare"): ("sea_lab", "compare", "sea_lab.compare"),
    ("sea_agent", "tune-pid"): ("sea_lab", "tune-pid", "sea_lab.tune_pid"),
    ("sea_data", "identify"): ("sea_lab", "identify", "sea_lab.identify"),
}


def moved_note(old_package: str, executable: str) -> str:
    new_package, new_executable, _ = MOVED[(old_package, executable)]
    return (f"`ros2 run {old_package} {executable}` is now `ros2 run {new_package} {new_executable}`; "
            f"the old name goes in the next release")


def run_moved(old_package: str, executable: str, argv: list[str] | None = None) -> NoReturn:
    """Say the new name on stderr, then become ``python -m`` the new module with the same arguments."""
    module = MOVED[(old_package, executable)][2]
    print(moved_note(old_package, executable), file=sys.stderr, flush=True)
    args = sys.argv[1:] if argv is None else argv
    os.execv(sys.executable, [sys.executable, "-m", module, *args])


def sea_agent_experiment() -> NoReturn:
    run_moved("sea_agent", "experiment")


def sea_agent_compare() -> NoReturn:
    run_moved("sea_agent", "compare")


def sea_agent_tune_pid() -> NoReturn:
    run_moved("sea_agent", "tune-pid")


def sea_data_identify() -> NoReturn:
    run_moved("sea_data", "identify")
