"""Every node rejects a bad value in its parameter file at start: non-zero exit, the parameter named."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.graph
CONFIG = Path(__file__).resolve().parent.parent / "config"

# (package, executable, parameter file, node name in the file, parameter, bad value)
CASES = [
    ("sea_sim", "sim", "sim.yaml", "sea_sim", "clock_mode", "turbo"),
    ("sea_driver", "driver", "driver.yaml", "sea_driver", "llc_port", 70000),
    ("sea_safety", "supervisor", "safety.yaml", "sea_safety", "agent_limit_a", 7.5),
    ("sea_safety", "supervisor", "safety.yaml", "sea_safety", "estop_q_rad", float("nan")),
    ("sea_agent", "trainer", "agent.yaml", "trainer", "formulation.control_rate_hz", -100.0),
    ("sea_agent", "trainer", "agent.yaml", "trainer", "ppo.clip_epsilon", "wide"),
    ("sea_data", "recorder", "recorder.yaml", "recorder", "compression", "lzma"),
    ("sea_agent", "pid", "agent.yaml", "pid", "pid.kp_a_per_n", -0.02),
    ("sea_agent", "evaluate", "agent.yaml", "evaluate", "formulation.episode_seconds", 0.0),
    # SCHED_FIFO runs 1..99: a priority outside it is a typo, not a wish for normal scheduling
    ("sea_agent", "trainer", "agent.yaml", "trainer", "realtime_priority", 150),
    ("sea_safety", "supervisor", "safety.yaml", "sea_safety", "realtime_priority", -5),
]


@pytest.mark.parametrize(("package", "executable", "file", "node", "name", "value"), CASES,
                         ids=[f"{c[1]}-{c[4]}" for c in CASES])
def test_bad_value_in_parameter_file_stops_the_node(package, executable, file, node, name, value,
                                                    ros_executable, tmp_path) -> None:
    params = yaml.safe_load((CONFIG / file).read_text())
    section = params.setdefault(node, {"ros__parameters": {}})["ros__parameters"]
    # the file may nest dotted names; a flat dotted key overrides either way
    section[name] = value
    bad = tmp_path / file
    bad.write_text(yaml.safe_dump(params))
    argv = [str(ros_executable(package, executable))]
    if executable == "evaluate":
        argv += ["--checkpoint", str(tmp_path / "none.pt")]
    argv += ["--realtime"] if package == "sea_agent" and executable != "recorder" else []
    result = subprocess.run([*argv, "--ros-args", "--params-file", str(bad)], capture_output=True, text=True,
                            timeout=120)
    output = result.stdout + result.stderr
    assert result.returncode != 0, output
    assert name in output, output
    assert "Traceback" not in output, output
