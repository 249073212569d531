"""`ros2 run sea_agent evaluate --checkpoint CKPT --trajectory {sine FREQ | chirp}`: a saved policy, no learning."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sea_agent import checkpoint as ckpt
from sea_agent.evaluation import EvaluationNode, add_common_options, main_for
from sea_agent.policy import FastPolicy, configure_torch_threads
from sea_msgs.msg import CurrentCommand


class Evaluate(EvaluationNode):
    """Deterministic policy (the Gaussian's mean) on a fixed trajectory (node name `evaluate`)."""

    node_name = "evaluate"
    kind = "ppo"
    source = CurrentCommand.SOURCE_AGENT

    def __init__(self, opts: argparse.Namespace) -> None:
        super().__init__("evaluate", opts)
        configure_torch_threads(1)
        state = ckpt.load(ckpt.resolve(opts.checkpoint))
        self.policy = FastPolicy(self.cfg)
        self.policy.load(ckpt.policy_weights(state))
        self.get_logger().info(f"policy version {self.policy.version} from {opts.checkpoint}")

    def compute_command(self, obs: list[float]) -> tuple[float, Any, int]:
        out = self.policy.act(obs, deterministic=True)
        return out.current_a, out, out.policy_version


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ros2 run sea_agent evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder")
    add_common_options(parser)
    return main_for(Evaluate, parser, args)


if __name__ == "__main__":
    sys.exit(main())
