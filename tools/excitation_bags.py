"""Excitation bags for `identify`: PID on the 50 N chirp plus a PRBS current dither, on the in-process plant.

Usage (from the repository root, after ``source install/setup.bash``)::

    python tools/excitation_bags.py --out runs/excitation --episodes 3 --seed 4000

Each episode runs on ``sea_agent.sim.env.SeaEnvCore`` (the learner's plant and supervisor, config/sim.yaml
and config/safety.yaml): the tuned PID (config/pid_tuned.yaml; the paper's gains if absent) tracks
the 50 N chirp 0.05 -> 0.35 Hz (``--open-loop``: no PID at all), and a PRBS of +-``--dither-a``
held for ``--hold-ticks`` ticks is added to its command, so the current is rich up to ~100 / (2 hold)
Hz while the loop stays safe. Every tick is written with the project's bag writer as the graph would
publish it: ``/sea/force``,
``/current_cmd`` (the current the supervisor let through, with its llc_seq), ``/joint_states`` and
``/agent/desired_force``. These bags come from the in-process loop, not from the graph's recorder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sea_agent.config import load_agent_config
from sea_agent.control.baselines import BaselineError, load_tuned_gains
from sea_agent.control.pid import PidController, PidGains
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_data.bags import EpisodeBagWriter, default_typestore
from sea_task.trajectory import chirp_for

T0_NS = 1_000_000_000_000


def write_episode(path: Path, seed: int, seconds: float, dither_a: float, hold_ticks: int, gains: PidGains) -> int:
    cfg = load_agent_config(overrides={"formulation.episode_seconds": seconds})
    chirp = chirp_for(cfg.formulation, seconds)
    core = SeaEnvCore(cfg, EnvConfig(seed=seed), chirp)
    pid = PidController(gains)
    rng = np.random.default_rng(seed)
    limit = cfg.formulation.current_limit_a
    types = default_typestore().types
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    Force, Cmd = types["sea_msgs/msg/ForceStamped"], types["sea_msgs/msg/CurrentCommand"]
    JointState = types["sensor_msgs/msg/JointState"]

    def header(ns: int):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="sea")

    obs = core.reset()[0]
    dither = 0.0
    k = 0
    with EpisodeBagWriter(path, custom_data={"excitation": f"pid chirp + PRBS {dither_a} A / {hold_ticks} ticks",
                                             "seed": str(seed)}) as bag:
        while True:
            ns, seq = T0_NS + k * 10_000_000, 4 * (k + 1)
            if k % hold_ticks == 0:
                dither = dither_a if rng.random() < 0.5 else -dither_a
            request = float(np.clip(pid.step(obs[4], obs[3]) + dither, -limit, limit))
            bag.write("/sea/force", ns, Force(header=header(ns), llc_seq=seq, force_n=float(obs[3])))
            bag.write("/agent/desired_force", ns, Force(header=header(ns), llc_seq=seq, force_n=float(obs[4])))
            bag.write("/joint_states", ns, JointState(header=header(ns), name=["sea_joint"],
                                                      position=np.array([obs[0]]), velocity=np.array([obs[1]]),
                                                      effort=np.array([], dtype=np.float64)))
            s = core.step(np.array([request / limit]))
            bag.write("/current_cmd", ns, Cmd(header=header(ns), llc_seq=seq, source=2,
                                              current_a=float(s.applied_current_a[0]), requested_a=request,
                                              limit=int(s.limit[0]), motor_enable=True, llc_rearm=False,
                                              policy_version=0))
            obs = s.obs[0]
            k += 1
            if s.terminated[0] or s.truncated[0]:
                return k


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("runs/excitation"), help="folder for the bags")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=4000, help="plant/PRBS seed of the first episode (+1 each)")
    p.add_argument("--dither-a", type=float, default=0.03, help="PRBS amplitude [A]")
    p.add_argument("--hold-ticks", type=int, default=3, help="PRBS hold [ticks]")
    p.add_argument("--open-loop", action="store_true", help="the PRBS alone (no PID, no force reference)")
    opts = p.parse_args(argv)
    try:
        gains = load_tuned_gains()
    except BaselineError:
        gains = PidGains()
    if opts.open_loop:
        gains = PidGains(kp_a_per_n=0.0, ki_a_per_n_s=0.0)
    for i in range(opts.episodes):
        path = opts.out / f"excitation_{i:03d}"
        n = write_episode(path, opts.seed + i, opts.seconds, opts.dither_a, opts.hold_ticks, gains)
        print(f"{path}: {n} ticks", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
