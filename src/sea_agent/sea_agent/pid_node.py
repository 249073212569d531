"""`ros2 run sea_agent pid --trajectory {sine FREQ | chirp}`: the paper's PID baseline on the same topics."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sea_agent.control_node import EpisodeData
from sea_agent.evaluate_node import EvaluationNode, add_common_options, main_for
from sea_agent.pid import PidController, PidGains
from sea_common.params import config_from, param_specs
from sea_msgs.msg import CurrentCommand

# The gains' fields are the parameters, as pid.<field>.
PID_PREFIX = "pid."
PID_SPECS = param_specs(PidGains, PID_PREFIX)


class Pid(EvaluationNode):
    """PID on the force error (node name `pid`); publishes as SOURCE_PID."""

    node_name = "pid"
    kind = "pid"
    source = CurrentCommand.SOURCE_PID

    def __init__(self, opts: argparse.Namespace) -> None:
        super().__init__("pid", opts, PID_SPECS)
        limits = PidGains(output_limit_a=self.cfg.formulation.current_limit_a, dt_s=1.0 / self.rate_hz)
        self.gains = config_from(limits, self.values, PID_PREFIX)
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
