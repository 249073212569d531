"""Runs written before the agent was split by role still resume and still go into compare.

The fixtures (test/fixtures/pre_layout/, made by the code of commit 2fd7189) pickle the old module paths
(``sea_agent.trajectory`` in a study's state); ``sea_agent.moved`` maps them to today's.
"""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "pre_layout"


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture
def old_study(tmp_path: Path) -> Path:
    folder = tmp_path / "study-smoke"
    shutil.copytree(FIXTURES / "study-smoke", folder)
    return folder


@pytest.fixture
def old_trainer_run(tmp_path: Path) -> Path:
    folder = tmp_path / "trainer-run"
    shutil.copytree(FIXTURES / "trainer-run", folder)
    return folder


def test_the_old_study_state_names_modules_that_moved() -> None:
    import zipfile

    with zipfile.ZipFile(FIXTURES / "study-smoke" / "paper-s1" / "checkpoints" / "state.pt") as z:
        pickled = b"".join(z.read(n) for n in z.namelist() if n.endswith("data.pkl"))
    assert b"sea_agent.trajectory" in pickled  # so the tests below exercise the module map


def test_an_old_study_state_loads_through_the_module_map_and_not_without_it() -> None:
    import torch

    from sea_agent.moved import torch_load
    from sea_task.trajectory import SineTrajectory

    path = FIXTURES / "study-smoke" / "paper-s1" / "checkpoints" / "state.pt"
    with pytest.raises(ModuleNotFoundError, match=r"sea_agent\.trajectory"):
        torch.load(path, weights_only=False)
    state = torch_load(path)
    assert state["episodes_done"] == 2

    def objects(value):
        yield value
        children = value.values() if isinstance(value, dict) else value if isinstance(value, list | tuple) else ()
        for child in children:
            yield from objects(child)

    assert any(isinstance(v, SineTrajectory) for v in objects(state["run"]["env"]))


def test_an_old_study_resumes_with_the_new_experiment(old_study: Path) -> None:
    from sea_lab import experiment

    assert experiment.main(["--resume", str(old_study), "--episodes", "3"]) == 0
    episodes = rows(old_study / "paper-s1" / "episodes.csv")
    assert [int(r["episode"]) for r in episodes] == [0, 1, 2]
    assert int(episodes[2]["seed"]) not in (int(episodes[0]["seed"]), int(episodes[1]["seed"]))
    from sea_agent.moved import torch_load

    assert torch_load(old_study / "paper-s1" / "checkpoints" / "state.pt")["episodes_done"] == 3
    summary = rows(old_study / "summary.csv")
    assert [(r["variant"], r["episodes"]) for r in summary] == [("paper", "3")]


def test_an_old_study_and_an_old_trainer_run_go_into_compare(old_study: Path, old_trainer_run: Path,
                                                              tmp_path: Path) -> None:
    from sea_lab import compare

    out = tmp_path / "cmp"
    assert compare.main(["--policies", f"study={old_study}:paper", f"trainer={old_trainer_run}",
                         "--baselines", "paper-pid", "--seeds", "1", "--episode-seconds", "1.0",
                         "--trajectories", "sine 0.1", "--out", str(out)]) == 0
    table = {r["controller"]: r for r in rows(out / "table.csv") if r["condition"] == "sine 0.1"}
    assert set(table) == {"study", "trainer", "paper-pid"}
    assert all(float(r["mae_n"]) > 0 for r in table.values())


def test_an_old_trainer_checkpoint_loads_into_todays_learner(old_trainer_run: Path) -> None:
    import torch

    from sea_agent.config import from_ros_parameters
    from sea_agent.ppo import checkpoint as ckpt
    from sea_agent.ppo.learner import Learner

    state = ckpt.load(ckpt.resolve(old_trainer_run))
    assert state.completed == 1 and state.policy_version == 1
    cfg = from_ros_parameters(state.config)
    learner = Learner(cfg, seed=cfg.formulation.seed)
    learner.load_state_dict(state.learner)
    assert learner.state_dict()["version"] == 1
    for name, tensor in state.learner["policy"].items():
        assert torch.equal(learner.state_dict()["policy"][name], tensor)


@pytest.mark.graph
def test_an_old_trainer_run_resumes_through_the_graph(old_trainer_run: Path, tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "sea_bringup", "train", "--free-ports", "--no-console",
                           "--resume", str(old_trainer_run), "--episodes", "2", "--episode-seconds", "2"],
                          capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    episodes = rows(old_trainer_run / "episodes.csv")
    assert [int(r["episode"]) for r in episodes if r["used_for_learning"] == "True"][-2:] == [0, 1]
    assert (old_trainer_run / "checkpoints" / "ckpt_000002.pt").is_file()
