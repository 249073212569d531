"""Every package (and the workspace's own tools and tests) is ruff clean."""

import shutil
import subprocess
from pathlib import Path

WORKSPACE = Path(__file__).resolve().parent.parent


def test_ruff_clean() -> None:
    ruff = shutil.which("ruff")
    assert ruff, "ruff is not installed: run make test (it sets up the environment)"
    result = subprocess.run([ruff, "check", "--no-cache", "."], cwd=WORKSPACE, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
