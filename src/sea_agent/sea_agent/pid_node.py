"""`ros2 run sea_agent pid --trajectory {sine FREQ | chirp}`: the paper's PID baseline on the same topics."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sea_agent.control_node import EpisodeData
from sea_agent.evaluation import EvaluationNode, add_common_options, main_for
from sea_agent.pid import PidController, PidGains
from sea_common.params import ParamSpec
from sea_msgs.msg import CurrentCommand

PID_SPECS = [
    ParamSpec("pid.kp_a_per_n", 0.02, "Proportional gain; paper Sec. IV-B: Kp = 0.02", "A/N", low=0.0, high=10.0),
    ParamSpec("pid.ki_a_per_n_s", 0.002, "Integral gain; paper Sec. IV-B: Ki = 0.002", "A/(N s)", low=0.0,
              high=10.0),
    ParamSpec("pid.kd_a_s_per_n", 0.0, "Derivative gain; paper Sec. IV-B: Kd = 0 (no effect found)", "A s/N",
              low=0.0, high=10.0),
    ParamSpec("pid.error_filter_hz", 1.0, "First-order low-pass on the force error; paper: 1 Hz (0 = none)", "Hz",
              low=0.0, high=50.0),
]


class Pid(EvaluationNode):
    """PID on the force error (node name `pid`); publishes as SOURCE_PID."""

    node_name = "pid"
    kind = "pid"
    source = CurrentCommand.SOURCE_PID

    def __init__(self, opts: argparse.Namespace) -> None:
        super().__init__("pid", opts, PID_SPECS)
        v = self.values
        self.gains = PidGains(kp_a_per_n=v["pid.kp_a_per_n"], ki_a_per_n_s=v["pid.ki_a_per_n_s"],
                              kd_a_s_per_n=v["pid.kd_a_s_per_n"], error_filter_hz=v["pid.error_filter_hz"],
                              output_limit_a=self.cfg.formulation.current_limit_a, dt_s=1.0 / self.rate_hz)
        self.pid = PidController(self.gains)

    def on_episode_start(self, episode: EpisodeData) -> None:
        super().on_episode_start(episode)
        self.pid.reset()

    def compute_command(self, obs: list[float]) -> tuple[float, Any, int]:
        return self.pid.step(obs[4], obs[3]), None, 0


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ros2 run sea_agent pid", description=__doc__.splitlines()[0])
    add_common_options(parser)
    return main_for(Pid, parser, args)


if __name__ == "__main__":
    sys.exit(main())
