"""The layout by role holds: who may import whom, every import declared in package.xml, no oversized module."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PYTHON_PACKAGES = ("sea_common", "sea_driver", "sea_safety", "sea_sim", "sea_task", "sea_agent", "sea_data", "sea_lab",
                   "sea_bringup", "sea_cli", "sea_console")

# Who may import whom (docs/architecture.md, "Packages"): the runtime at the bottom, the bring-up on top.
ALLOWED = {
    "sea_common": {"sea_msgs"},  # the tick subscriber knows the sensor messages
    "sea_driver": {"sea_common", "sea_msgs"},
    "sea_safety": {"sea_common", "sea_msgs"},
    "sea_sim": {"sea_common", "sea_msgs"},
    "sea_task": {"sea_common"},  # the learning problem: no torch, no ROS
    "sea_agent": {"sea_common", "sea_msgs", "sea_task", "sea_safety", "sea_sim"},
    "sea_data": {"sea_common", "sea_msgs", "sea_task"},
    "sea_lab": {"sea_common", "sea_msgs", "sea_task", "sea_safety", "sea_sim", "sea_agent", "sea_data"},
    "sea_bringup": {"sea_common", "sea_msgs", "sea_data"},
    "sea_cli": {"sea_common", "sea_msgs", "sea_data"},  # the ros2 verbs of a wheel install; bag record: sea_data
    "sea_console": {"sea_common", "sea_msgs", "sea_data"},  # beside the graph: its topics, services, bag types
}
# Inside sea_agent, by role (subpackage -> the subpackages it may import; "" is the top-level modules).
AGENT_ALLOWED = {
    "": {""},  # config, run_dir
    "control": {""},
    "ppo": {"", "control"},
    "sim": {"", "control", "ppo"},
    "nodes": {"", "control", "ppo"},  # a node never runs the in-process simulator
}
# Python module -> the package.xml key that provides it (ROS packages are their own key).
THIRD_PARTY_KEYS = {
    "numpy": "python3-numpy", "yaml": "python3-yaml", "torch": "python3-pytorch-pip",
    "torchrl": "python3-torchrl-pip", "tensordict": "python3-tensordict-pip", "numba": "python3-numba",
    "matplotlib": "python3-matplotlib", "rosbags": "python3-rosbags-pip", "ruamel": "python3-ruamel.yaml",
    "mcap": "python3-mcap-pip", "optuna": "python3-optuna-pip", "fastapi": "python3-fastapi",
    "uvicorn": "python3-uvicorn", "pydantic": "python3-pydantic", "foxglove": "python3-foxglove-sdk-pip",
    "selenium": "python3-selenium", "gymnasium": "python3-gymnasium-pip", "ray": "python3-ray-pip",
    "minari": "python3-minari-pip",
}
ROS_MODULES = {"rclpy", "rcl_interfaces", "std_msgs", "std_srvs", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs",
               "builtin_interfaces", "rosidl_parser", "ament_index_python", "sea_msgs", *PYTHON_PACKAGES}
MAX_LINES = 800


def imported_modules(package: str) -> set[str]:
    """Top-level names of every module the package's own code imports (tests left out)."""
    names: set[str] = set()
    for path in (SRC / package / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - {package} - set(sys.stdlib_module_names) - {"__future__"}


def declared(package: str) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text for e in root if e.tag in ("depend", "exec_depend") and e.text}


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_imports_follow_the_layout(package: str) -> None:
    ours = {m for m in imported_modules(package) if m.startswith("sea_")}
    assert ours <= ALLOWED[package], f"{package} imports {sorted(ours - ALLOWED[package])}: not allowed by the layout"


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_package_xml_declares_every_import(package: str) -> None:
    missing = []
    for module in sorted(imported_modules(package)):
        key = module if module in ROS_MODULES else THIRD_PARTY_KEYS.get(module)
        assert key is not None, f"{package} imports {module}: add it to THIRD_PARTY_KEYS with its package.xml key"
        if key not in declared(package):
            missing.append(key)
    assert not missing, f"src/{package}/package.xml lacks <exec_depend> for {missing}"


def agent_imports() -> dict[str, set[str]]:
    """sea_agent's subpackage of each module -> the sea_agent subpackages its imports name."""
    root = SRC / "sea_agent" / "sea_agent"
    out: dict[str, set[str]] = {}
    for path in root.rglob("*.py"):
        role = path.parent.name if path.parent != root else ""
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for mod in mods:
                parts = mod.split(".")
                if parts[0] == "sea_agent" and len(parts) > 1:
                    sub = parts[1] if parts[1] in AGENT_ALLOWED else ""
                    out.setdefault(role, set()).add(sub)
    return out


def test_the_agents_subpackages_follow_their_roles() -> None:
    found = agent_imports()
    assert set(found) <= set(AGENT_ALLOWED), f"sea_agent has subpackages the map does not know: {sorted(found)}"
    for role, subs in found.items():
        extra = subs - AGENT_ALLOWED[role] - {role}
        assert not extra, f"sea_agent/{role or '.'} imports sea_agent's {sorted(extra)}: not allowed by its role"


def test_the_task_package_needs_no_torch() -> None:
    assert not imported_modules("sea_task") & {"torch", "tensordict", "torchrl", "rclpy"}


def test_the_agent_holds_no_bag_bringup_or_cli_code() -> None:
    assert not imported_modules("sea_agent") & {"rosbags", "mcap", "sea_data", "sea_lab", "sea_bringup", "sea_driver"}
    assert not (SRC / "sea_agent" / "sea_agent" / "cli").exists()


def test_no_module_above_the_size_limit() -> None:
    big = {str(p.relative_to(SRC)): n for p in SRC.rglob("*.py")
           if "test" not in p.parts and (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not big, f"modules over {MAX_LINES} lines (split them by role): {big}"


def test_the_architecture_page_lists_the_topic_table() -> None:
    from sea_common import topics

    page = (SRC.parent / "docs" / "architecture.md").read_text()
    rows = {}
    for line in page.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0].startswith("/") and " " not in cells[0]:
            rows[cells[0]] = cells[1].split()[0]
    table = {t.name: t.msgtype.replace("/msg/", "/") for t in topics.TOPICS.values()}
    table.update({s.name: s.srvtype for s in topics.SERVICES.values()})
    assert rows == table, "docs/architecture.md's topic table and sea_common/topics.py differ"
    for topic in topics.TOPICS.values():
        row = next(line for line in page.splitlines() if line.startswith(f"| {topic.name} |"))
        assert f"| {topic.qos.name}" in row, f"{topic.name}: the page's QoS is not '{topic.qos.name}'"


def test_the_recorder_config_records_the_topic_tables_recorded_topics() -> None:
    import yaml

    from sea_common import topics

    doc = yaml.safe_load((SRC.parent / "config" / "recorder.yaml").read_text())
    listed = next(iter(doc.values()))["ros__parameters"]["topics"]
    assert sorted(listed) == sorted(topics.RECORDED_TOPICS), "config/recorder.yaml and topics.py's recorded differ"
