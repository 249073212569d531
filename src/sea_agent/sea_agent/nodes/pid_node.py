"""`ros2 run sea_agent pid --trajectory SPEC [--gains paper|tuned] [--controller pid|dob]`: a baseline."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sea_agent.control.baselines import DOB_FILE, TUNED_FILE, dob_from_params
from sea_agent.control.dob import DobController
from sea_agent.control.pid import PidController, PidGains
from sea_agent.nodes.control_node import EpisodeData
from sea_agent.nodes.evaluate_node import EvaluationNode, add_common_options, main_for
from sea_common.packages import PackageError, config_file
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
        self.pid: PidController | DobController = PidController(self.gains)
        if opts.controller == "dob":
            # The identified model's coefficient lists are arrays, outside the parameter specs' scalar types.
            dob = {"dob.model_a": [0.0], "dob.model_b": [1.0], "dob.q_cutoff_hz": 2.0, "dob.q_order": 2}
            values = {name: self.declare_parameter(name, default).value for name, default in dob.items()}
            self.pid = DobController(self.gains, dob_from_params(
                {k: list(v) if k.startswith("dob.model") else v for k, v in values.items()}))
        self.get_logger().info(f"{opts.controller} with gains {self.gains}")

    def on_episode_start(self, episode: EpisodeData) -> None:
        super().on_episode_start(episode)
        self.pid.reset()

    def compute_command(self, obs: list[float]) -> tuple[float, Any, int]:
        return self.pid.step(obs[4], obs[3]), None, 0


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ros2 run sea_agent pid", description=__doc__.splitlines()[0])
    add_common_options(parser)
    parser.add_argument("--gains", choices=("paper", "tuned"), default="paper",
                        help=f"paper: Kp 0.02, Ki 0.002 (default); tuned: config/{TUNED_FILE} (tune-pid)")
    parser.add_argument("--controller", choices=("pid", "dob"), default="pid",
                        help=f"pid (default) or dob: DOB + PID from config/{DOB_FILE} (tune-pid --controller dob)")
    argv = list(sys.argv if args is None else args)
    known, _ = parser.parse_known_args(argv[1:])
    extra = {"tuned": TUNED_FILE} if known.gains == "tuned" else {}
    if known.controller == "dob":
        extra = {"dob": DOB_FILE}  # its own PID gains come with it
    if extra and "--params-file" not in argv:
        try:
            files = [config_file("agent.yaml"), *(config_file(f) for f in extra.values())]
        except PackageError as exc:
            print(f"[pid] error: {exc}", file=sys.stderr)
            return 2
        argv += ["--ros-args", *(a for f in files for a in ("--params-file", str(f)))]
    return main_for(Pid, parser, argv)


if __name__ == "__main__":
    sys.exit(main())
