"""The soak's short version in the graph tier: one fault of each kind on the lockstep motor path, 0 violations."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph

WORKSPACE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(WORKSPACE / "bench"))
from bench_soak import FAULTS  # noqa: E402


@pytest.mark.timeout(900)  # a cap, not a timing: about 1.5 min of wall time on an idle 2-core machine
def test_one_fault_of_each_kind_and_the_ground_truth_shows_no_violation() -> None:
    proc = subprocess.run([sys.executable, str(WORKSPACE / "bench" / "bench_soak.py"), "--faults", str(len(FAULTS)),
                           "--seed", "5"], capture_output=True, text=True, timeout=850, cwd=WORKSPACE)
    out = proc.stdout + proc.stderr
    counts = {m.group(1): int(m.group(2)) for m in re.finditer(r"^soak: fault (\w+): (\d+)$", out, re.M)}
    assert counts == dict.fromkeys(FAULTS, 1), out[-3000:]
    last = out.strip().splitlines()[-1]
    summary = re.fullmatch(r"soak: (\d+) faults, (\d+) violations, 0 episodes lost, (\d+) restarts, .*", last)
    assert summary is not None, out[-3000:]
    assert int(summary.group(1)) == len(FAULTS) and summary.group(2) == "0" and int(summary.group(3)) == 3, last
    assert proc.returncode == 0, out[-3000:]
