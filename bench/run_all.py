"""`make bench`: every benchmark of the project, one after the other, with a summary (results in bench/results/).

    make bench                 # the quick set (a few minutes)
    make bench ARGS="--full"   # plus the long runs: 5 min graph soak, 300-episode learning run
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"

QUICK = [
    ("plant", ["bench/bench_plant.py", "--runs", "3", "--seconds", "5"]),
    ("policy", ["bench/bench_policy.py", "--steps", "5000", "--memory-updates", "10"]),
    ("graph", ["bench/bench_graph.py", "--duration", "30"]),
    ("recorder", ["bench/bench_recorder.py", "--seconds", "20"]),
    ("train_speed", ["bench/bench_train_speed.py", "--episodes", "3", "--episode-seconds", "20"]),
    ("hop", ["bench/bench_rclpy_hop.py", "--repeats", "2"]),
    ("console_latency", ["bench/bench_console.py", "latency", "--repeats", "20"]),
    ("console_tap", ["bench/bench_console.py", "latency", "--via", "browser", "--repeats", "20"]),
    ("fused", ["bench/bench_fused.py", "--pairs", "2", "--stack", "1", "4", "--stack-repeats", "1"]),
    ("collect", ["bench/bench_collect.py", "--repeats", "2"]),
]
FULL = [
    ("plant", ["bench/bench_plant.py"]),
    ("policy", ["bench/bench_policy.py"]),
    ("graph", ["bench/bench_graph.py", "--duration", "300"]),
    ("recorder", ["bench/bench_recorder.py", "--seconds", "60", "--repeats", "3"]),
    ("train_speed", ["bench/bench_train_speed.py", "--episodes", "5", "--episode-seconds", "60", "--recorder"]),
    ("hop", ["bench/bench_rclpy_hop.py", "--round-trips", "10000", "--repeats", "5"]),
    ("learning", ["bench/bench_learning.py", "--episodes", "300", "--no-async"]),
    ("console_latency", ["bench/bench_console.py", "latency", "--repeats", "20"]),
    ("console_tap", ["bench/bench_console.py", "latency", "--via", "browser", "--repeats", "20"]),
    ("console_jitter", ["bench/bench_console.py", "jitter", "--phase-seconds", "15", "--phases", "8"]),
    ("console_speed", ["bench/bench_console.py", "speed", "--phase-seconds", "20", "--phases", "8"]),
    ("fused", ["bench/bench_fused.py"]),
    ("collect", ["bench/bench_collect.py", "--k", "1", "2", "4", "8"]),
    ("peer", ["bench/bench_peer.py"]),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the long benchmarks too")
    ap.add_argument("--only", nargs="*", help="run only these: plant policy graph recorder train_speed hop "
                    "learning console_latency console_tap console_jitter console_speed fused collect peer")
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    failed = []
    for name, argv in FULL if args.full else QUICK:
        if args.only and name not in args.only:
            continue
        script = ROOT / argv[0]
        if not script.is_file():
            print(f"== {name}: {argv[0]} missing", flush=True)
            failed.append(name)
            continue
        print(f"== {name}: python {' '.join(argv)}", flush=True)
        t0 = time.monotonic()
        cmd = [sys.executable, str(script), *argv[1:]]
        if name != "learning":
            cmd += ["--json", str(RESULTS / f"{name}.json")]
        rc = subprocess.call(cmd, cwd=ROOT)
        print(f"== {name}: exit {rc} after {time.monotonic() - t0:.0f} s", flush=True)
        if rc != 0:
            failed.append(name)
    print("benchmarks failed: " + ", ".join(failed) if failed else "all benchmarks ran; figures in bench/results/")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
