"""The soak's short version in the graph tier: one fault of each kind on the lockstep training graph (trainer,
recorder, console under the bring-up), 0 violations on the ground truth, 0 episodes lost."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph

WORKSPACE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(WORKSPACE / "bench"))
from bench_soak import FAULTS, KILLED  # noqa: E402


@pytest.mark.timeout(1500)  # a cap, not a timing: about 6 min of wall time on an idle 2-core machine
def test_one_fault_of_each_kind_on_the_training_graph_and_nothing_is_violated_or_lost(tmp_path: Path) -> None:
    from sea_data.bags import bag_info

    kinds = FAULTS["train"]
    folder = tmp_path / "soak"
    proc = subprocess.run([sys.executable, str(WORKSPACE / "bench" / "bench_soak.py"), "--faults", str(len(kinds)),
                           "--seed", "3", "--episode-seconds", "4", "--keep", str(folder)],
                          capture_output=True, text=True, timeout=1450, cwd=WORKSPACE)
    out = proc.stdout + proc.stderr
    log = folder / "bringup.log"
    if proc.returncode != 0 and log.is_file():  # what the graph said, for the failure report
        out += "\n--- bringup.log (end) ---\n" + log.read_text(errors="replace")[-6000:]
    counts = {m.group(1): int(m.group(2)) for m in re.finditer(r"^soak: fault (\w+): (\d+)$", out, re.M)}
    assert counts == dict.fromkeys(kinds, 1), out[-10000:]
    last = (proc.stdout.strip().splitlines() or [""])[-1]
    summary = re.fullmatch(r"soak: (\d+) faults, (\d+) violations, (\d+) episodes lost, (\d+) restarts, .*", last)
    assert summary is not None, out[-10000:]
    killed = [k for k in kinds if k in KILLED]
    assert (int(summary.group(1)), summary.group(2), summary.group(3)) == (len(kinds), "0", "0"), out[-10000:]
    assert int(summary.group(4)) == len(killed), last  # the bring-up restarted each killed node once
    assert proc.returncode == 0, out[-10000:]
    # The soak's own bag holds the ground truth it was checked on; the trainer learned across the faults.
    info = bag_info(folder / "soak_bag")
    assert info.custom_data["kind"] == "soak" and info.counts["/sea_sim/ground_truth"] > 1000, info.counts
    learned = int(re.search(r"^soak: episodes_learned: (\d+)$", out, re.M).group(1))
    assert learned >= 2, out[-10000:]
