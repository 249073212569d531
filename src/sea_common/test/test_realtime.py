"""sea_common.realtime: SCHED_FIFO on every thread of a process, or a clear refusal."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sea_common.realtime import RealtimeError, set_process_fifo

CAP_SYS_NICE = 23

CHILD = """
import json, os, threading, time
from sea_common.realtime import RealtimeError, set_process_fifo, thread_ids
stop = threading.Event()
threading.Thread(target=stop.wait, daemon=True).start()  # a thread that exists before the call
try:
    n = set_process_fifo(5)
except RealtimeError as exc:
    print(json.dumps({"error": str(exc)}))
else:
    later = threading.Thread(target=stop.wait, daemon=True)  # a thread started after the call
    later.start()
    time.sleep(0.05)
    policies = [os.sched_getscheduler(tid) for tid in thread_ids()]
    print(json.dumps({"changed": n, "policies": policies, "fifo": os.SCHED_FIFO}))
stop.set()
"""


def has_cap_sys_nice() -> bool:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("CapEff:"):
            return bool(int(line.split()[1], 16) >> CAP_SYS_NICE & 1)
    return False


def test_priority_zero_changes_nothing() -> None:
    before = os.sched_getscheduler(0)
    assert set_process_fifo(0) == 0
    assert os.sched_getscheduler(0) == before


def test_out_of_range_priority_is_refused_with_the_range() -> None:
    with pytest.raises(RealtimeError, match=r"outside 1\.\.99"):
        set_process_fifo(1000)


def test_every_thread_gets_fifo_or_a_clear_refusal() -> None:
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if has_cap_sys_nice():
        assert "error" not in result, result
        assert result["changed"] >= 2
        assert set(result["policies"]) == {result["fifo"]}, "every thread, also one started after the call"
    else:
        assert "CAP_SYS_NICE" in result["error"] and "realtime_priority" in result["error"]
