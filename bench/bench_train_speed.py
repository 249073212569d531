"""Graph speed in simulated time: the trainer on sea_sim + driver + safety (+ recorder), as x real time.

Starts the stand in lockstep, runs the trainer for a few episodes and reads the run's episodes.csv
(simulated seconds / wall seconds per episode) and updates.csv (update time per episode). It also
samples every process's CPU time (psutil; the trainer's learner child counted apart): which process
the lockstep tick waits on is the question behind the graph's speed.

    python bench/bench_train_speed.py --episodes 4 --episode-seconds 20 [--recorder] [--executor standard] [--console]

``--executor`` picks the stand's and the trainer's executor (SEA_EXECUTOR, sea_driver/executor.py): the
A/B of LeanExecutor against rclpy's SingleThreadedExecutor. ``--console`` also runs sea_console with
one WebSocket client reading every frame (a browser left open): the console's cost to the graph.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "config"


def exe(package: str, name: str) -> str:
    from sea_common.packages import PackageError, find_executable

    try:
        return str(find_executable(package, name))
    except PackageError as exc:
        sys.exit(f"{exc}: run `make setup` and `source install/setup.bash`")


def free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start(argv: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(argv, stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True, env=env)


class CpuSampler:
    """Last-seen CPU seconds (user + system) of each process, and of the trainer's children apart."""

    def __init__(self, procs: dict[str, subprocess.Popen]) -> None:
        import psutil

        self.procs = {name: psutil.Process(p.pid) for name, p in procs.items()}
        self.seconds: dict[str, float] = {}

    def sample(self) -> None:
        import psutil

        for name, proc in self.procs.items():
            try:
                t = proc.cpu_times()
                self.seconds[name] = t.user + t.system
                if name == "trainer":
                    learner = sum(sum(c.cpu_times()[:2]) for c in proc.children(recursive=True))
                    self.seconds["trainer learner"] = max(self.seconds.get("trainer learner", 0.0), learner)
            except psutil.Error:
                pass  # exited between samples: keep the last figure


CONSOLE_TOKEN = "bench-train-speed-console-token"
CONSOLE_FRAMES = [0]  # frames the WebSocket client read


def start_console(env: dict[str, str], work: Path) -> subprocess.Popen:
    """sea_console on a free port, and a thread that reads its frames like an open browser tab."""
    import socket
    import threading

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = start([exe("sea_console", "console"), "--port", str(port), "--no-foxglove", "--ros-args", "-p",
                  "use_sim_time:=true"], work / "console.log", dict(env, SEA_CONSOLE_TOKEN=CONSOLE_TOKEN))

    def read() -> None:
        import websockets.sync.client as ws_client

        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with ws_client.connect(f"ws://127.0.0.1:{port}/ws") as ws:
                    ws.send(json.dumps({"token": CONSOLE_TOKEN}))
                    while True:
                        ws.recv()
                        CONSOLE_FRAMES[0] += 1
            except OSError:
                time.sleep(0.5)  # not listening yet
            except Exception:
                return  # closed at the end of the run

    threading.Thread(target=read, daemon=True).start()
    return proc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--episode-seconds", type=float, default=20.0)
    ap.add_argument("--recorder", action="store_true", help="also run the recorder (bags)")
    ap.add_argument("--executor", choices=("lean", "standard"), default="lean",
                    help="the nodes' executor (SEA_EXECUTOR): LeanExecutor or rclpy's SingleThreadedExecutor")
    ap.add_argument("--console", action="store_true",
                    help="also run sea_console, with a WebSocket client reading its frames")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from sea_common.dds import dds_env

    # The bring-up's DDS set-up (config/fastdds_localhost.xml, or a profile already in the environment).
    env = dds_env(base=dict(os.environ, ROS_DOMAIN_ID=str(random.randint(120, 200)), SEA_EXECUTOR=args.executor))
    work = Path(tempfile.mkdtemp(prefix="sea-speed-"))
    run = work / "run"
    # UDP ports of our own: another stand on this machine may hold the configured ones.
    llc, local = free_udp_port(), free_udp_port()
    sim_params = ["-p", "clock_mode:=lockstep", "-p", "use_sim_time:=true", "-p", f"port:={llc}",
                  "-p", f"driver_port:={local}"]
    stand = [
        start([exe("sea_sim", "sim"), "--ros-args", "--params-file", str(CONFIG / "sim.yaml"), *sim_params],
              work / "sim.log", env),
        start([exe("sea_driver", "driver"), "--ros-args", "--params-file", str(CONFIG / "driver.yaml"), "-p",
               "use_sim_time:=true", "-p", f"llc_port:={llc}", "-p", f"local_port:={local}"],
              work / "driver.log", env),
        start([exe("sea_safety", "supervisor"), "--ros-args", "--params-file", str(CONFIG / "safety.yaml"), "-p",
               "use_sim_time:=true"], work / "safety.log", env),
    ]
    if args.recorder:
        stand.append(start([exe("sea_data", "recorder"), "--ros-args", "--params-file",
                            str(CONFIG / "recorder.yaml"), "-p", "use_sim_time:=true", "-p", f"run_dir:={run}"],
                           work / "recorder.log", env))
    names = ["sim", "driver", "supervisor"] + (["recorder"] if args.recorder else [])
    if args.console:
        stand.append(start_console(env, work))
        names.append("console")
    t0 = time.monotonic()
    trainer = subprocess.Popen([exe("sea_agent", "trainer"), "--episodes", str(args.episodes), "--episode-seconds",
                                str(args.episode_seconds), "--run-dir", str(run)], env=env,
                               stdout=(work / "trainer.log").open("wb"), stderr=subprocess.STDOUT)
    cpu = CpuSampler({**dict(zip(names, stand, strict=True)), "trainer": trainer})
    while trainer.poll() is None:
        cpu.sample()
        time.sleep(0.5)
        if time.monotonic() - t0 > 3600:
            trainer.kill()
    wall = time.monotonic() - t0
    console_frames = CONSOLE_FRAMES[0]
    for p in stand:
        os.killpg(p.pid, signal.SIGINT)
    for p in stand:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
    if trainer.returncode != 0:
        print((work / "trainer.log").read_text()[-3000:])
        return 1
    episodes = list(csv.DictReader((run / "episodes.csv").open()))
    updates = list(csv.DictReader((run / "updates.csv").open())) if (run / "updates.csv").exists() else []
    speeds = [float(r["speed_x_realtime"]) for r in episodes]
    result = {
        "episodes": len(episodes), "episode_seconds": args.episode_seconds, "recorder": args.recorder,
        "executor": args.executor, "console": args.console, "console_frames_read": console_frames,
        "speed_x_realtime_median": statistics.median(speeds), "speed_x_realtime_min": min(speeds),
        "speed_x_realtime_max": max(speeds), "steps_per_episode": [int(r["steps"]) for r in episodes],
        "update_time_s_median": statistics.median(float(u["update_time_s"]) for u in updates) if updates else None,
        "trainer_wall_s_including_start": wall,
        "cpu_cores_used": {k: round(v / wall, 3) for k, v in cpu.seconds.items()},
        # The stand ticks between episodes too (lockstep at full speed while the trainer waits): CPU per
        # simulated tick is estimated from the graph's cores over the median speed (100 ticks per second).
        "graph_cpu_ms_per_tick_estimate": round(
            10.0 * sum(v for k, v in cpu.seconds.items() if k != "trainer learner") / wall
            / statistics.median(speeds), 2),
        "load_average_1min": os.getloadavg()[0],
    }
    recorder = "with" if args.recorder else "without"
    console = ", with the console" if args.console else ""
    print(f"graph speed (lockstep, {recorder} recorder{console}, {args.executor} executor): median "
          f"{result['speed_x_realtime_median']:.2f}x real time (min {min(speeds):.2f}, max {max(speeds):.2f}) over "
          f"{len(episodes)} episodes of {args.episode_seconds:.0f} s; update "
          f"{result['update_time_s_median'] or float('nan'):.1f} s per episode")
    print("CPU cores used (CPU s / wall s): " + ", ".join(f"{k} {v:.2f}" for k, v in result["cpu_cores_used"].items())
          + f"; load average {result['load_average_1min']:.1f}")
    print(f"graph CPU per simulated tick (estimate): {result['graph_cpu_ms_per_tick_estimate']:.2f} ms")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
