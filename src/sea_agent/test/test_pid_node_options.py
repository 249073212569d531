"""`pid --gains tuned` / `--controller dob`: which parameter files reach the node (no graph needed)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from sea_agent.nodes import pid_node
from sea_common.packages import PackageError

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture()
def captured(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    calls: list[list[str]] = []
    monkeypatch.setattr(pid_node, "main_for", lambda cls, parser, argv: calls.append(list(argv)) or 0)
    return calls


def files_of(argv: list[str]) -> list[str]:
    return [Path(argv[i + 1]).name for i, a in enumerate(argv) if a == "--params-file"]


@pytest.mark.parametrize(("options", "expected"), [
    ([], []),
    (["--gains", "paper"], []),
    (["--gains", "tuned"], ["agent.yaml", "pid_tuned.yaml"]),
    (["--controller", "dob"], ["agent.yaml", "pid_dob.yaml"]),
])
def test_the_chosen_baseline_file_follows_agent_yaml(options: list[str], expected: list[str], tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch,
                                                     captured: list[list[str]]) -> None:
    shutil.copy(ROOT / "config" / "agent.yaml", tmp_path / "agent.yaml")
    (tmp_path / "pid_tuned.yaml").write_text("pid:\n  ros__parameters: {pid.kp_a_per_n: 0.01}\n")
    (tmp_path / "pid_dob.yaml").write_text("pid:\n  ros__parameters: {dob.q_cutoff_hz: 2.0}\n")
    monkeypatch.setenv("SEA_CONFIG_DIR", str(tmp_path))
    assert pid_node.main(["pid", "--trajectory", "sine", "0.1", *options]) == 0
    # No extra file: main_for adds agent.yaml itself, as before this option existed.
    assert files_of(captured[0]) == expected


def test_a_missing_tuned_file_is_one_line_and_exit_2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     captured: list[list[str]],
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    def only_here(name: str) -> Path:  # no installed share copy to fall back on
        if not (tmp_path / name).is_file():
            raise PackageError(f"parameter file {name} not found")
        return tmp_path / name

    shutil.copy(ROOT / "config" / "agent.yaml", tmp_path / "agent.yaml")
    monkeypatch.setattr(pid_node, "config_file", only_here)
    assert pid_node.main(["pid", "--gains", "tuned"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pid_tuned.yaml" in err and len(err.splitlines()) == 1
    assert not captured, "the node must not start"


@pytest.mark.parametrize(("controller", "file", "kind"), [("pid", "pid_tuned.yaml", "PidController"),
                                                          ("dob", "pid_dob.yaml", "DobController")])
def test_the_node_builds_the_committed_baseline_from_its_ros_parameters(controller: str, file: str, kind: str,
                                                                        tmp_path: Path) -> None:
    import argparse

    import rclpy

    from sea_agent.control.baselines import dob_from_params, gains_from_params, read_params

    params = read_params(ROOT / "config" / file)
    rclpy.init(args=["pid", "--ros-args", "--params-file", str(ROOT / "config" / "agent.yaml"),
                     "--params-file", str(ROOT / "config" / file)])
    try:
        opts = argparse.Namespace(trajectory=["sine", "0.1"], seed=None, episodes=1, episode_seconds=1.0,
                                  out=tmp_path / "run", realtime=True, gains="tuned", controller=controller)
        node = pid_node.Pid(opts)
        assert type(node.pid).__name__ == kind
        assert node.gains == gains_from_params(params), "the ROS parameters are the file's gains"
        if controller == "dob":
            assert node.pid.settings == dob_from_params(params)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
