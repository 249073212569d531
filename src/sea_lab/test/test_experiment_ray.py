"""`experiment STUDY --ray`: a shrunken smoke study on a local Ray instance equals the local workers' run,
also with a task's worker killed mid-study; bad --ray input."""

import csv
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
import yaml

import sea_lab
from sea_lab.experiment import main

# A local Ray start and its workers' imports of torch take seconds on an idle machine and minutes on a
# loaded 2-core one; the module's first test also waits for the shared fixtures (the local run, Ray).
pytestmark = pytest.mark.timeout(900)
ROOT = Path(__file__).resolve().parents[3]
SMALL = {"ppo.hidden_units": 32, "ppo.num_epochs": 2, "ppo.train_batch_size": 150}
# Timing columns: the only ones two runs of the same seeds may differ in.
WALL_COLUMNS = {"train_wall_s", "wall_time_s", "speed_x_realtime", "update_time_s"}
RUNS = ("paper-s1", "paper-s2")
LONG_EPISODES = 40


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [{k: v for k, v in r.items() if k not in WALL_COLUMNS} for r in csv.DictReader(f)]


def episodes_done(run_dir: Path) -> int:
    path = run_dir / "checkpoints" / "state.pt"
    return torch.load(path, weights_only=False)["episodes_done"] if path.is_file() else 0


def assert_same_study(a: Path, b: Path) -> None:
    """Equal to the last digit but for wall times: the same function on the same stacks, seeded alike,
    gives the same floats (as test_experiment's resume test holds a resumed run equal to a straight one)."""
    assert rows(a / "summary.csv") == rows(b / "summary.csv")
    for run in RUNS:
        for name in ("episodes.csv", "updates.csv"):
            assert rows(a / run / name) == rows(b / run / name), f"{run}/{name}"
        sa = torch.load(a / run / "checkpoints" / "state.pt", weights_only=False)["run"]["learner"]
        sb = torch.load(b / run / "checkpoints" / "state.pt", weights_only=False)["run"]["learner"]
        for key in sa["policy"]:
            assert torch.equal(sa["policy"][key], sb["policy"][key]), f"{run}: {key}"


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """The smoke study shrunk as test_experiment.py shrinks it: 2 seeds x 4 episodes of 2 s, small nets."""
    doc = yaml.safe_load((ROOT / "config" / "experiments" / "smoke.yaml").read_text())
    doc.update(seeds=2, episodes=4, episode_seconds=2.0, checkpoint_every=1, progress_every=1, base=SMALL)
    path = tmp_path_factory.mktemp("study") / "study.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture(scope="module")
def local_run(study, tmp_path_factory) -> Path:
    """The study on two local worker processes: what the Ray runs must equal."""
    out = tmp_path_factory.mktemp("local") / "study"
    assert main([str(study), "--workers", "2", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def long_study(study, tmp_path_factory) -> tuple[Path, Path]:
    """The study at 40 episodes, and its local workers' run: long enough that a Ctrl-C sent at the first
    checkpoint lands mid-study on an idle machine too (4 tiny episodes end within the stop's latency)."""
    doc = yaml.safe_load(study.read_text())
    doc.update(episodes=LONG_EPISODES)
    path = tmp_path_factory.mktemp("long") / "study.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = path.parent / "local"
    assert main([str(path), "--workers", "2", "--out", str(out)]) == 0
    return path, out


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for the module (a start costs seconds); `--ray` uses it as it is."""
    from sea_lab import experiment_ray

    session = experiment_ray.connect("local", 2)
    yield session
    session.close()


def test_a_study_on_ray_equals_the_local_workers_run(study, local_run, ray_instance, tmp_path, capsys):
    out = tmp_path / "study"
    assert main([str(study), "--ray", "--workers", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "on 2 Ray task(s) on this process's Ray" in printed and "ETA" in printed
    assert "100 %" in printed  # every round report reached the parent's progress line
    assert_same_study(out, local_run)
    assert (out / "plots" / "smoke_episode_reward.png").stat().st_size > 1000


def parent_pid(pid: int) -> int:
    return int((Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[1])


def ray_task_pids() -> list[int]:
    """Workers of this process's Ray instance (children of its raylet, which is our child) that run one
    of the study's tasks (Ray titles a busy worker ray::<function>); never another session's Ray."""
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            if (entry.name.isdigit() and (entry / "cmdline").read_bytes().startswith(b"ray::_train_stack")
                    and parent_pid(parent_pid(int(entry.name))) == os.getpid()):
                pids.append(int(entry.name))
        except (OSError, ValueError, IndexError):  # a process that ended meanwhile
            continue
    return pids


def at_checkpoint(out: Path, which, act) -> threading.Thread:
    """A thread calling act() once which() (all/any) of the runs in out has its first checkpoint, until
    act() returns True or 240 s pass."""
    def watch() -> None:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            try:
                if which(episodes_done(out / run) >= 1 for run in RUNS) and act():
                    return
            except (OSError, EOFError, RuntimeError):  # a checkpoint being replaced: look again
                pass
            time.sleep(0.02)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def test_a_killed_task_reruns_from_its_checkpoints_and_the_study_ends_alike(long_study, ray_instance, tmp_path,
                                                                          capsys):
    study, local_run = long_study  # 4 tiny episodes may all end before the kill on an idle machine
    out = tmp_path / "study"
    killed: list[int] = []

    def kill_a_task_mid_study() -> bool:
        pids = ray_task_pids()
        if pids:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])
        return bool(pids)

    watcher = at_checkpoint(out, all, kill_a_task_mid_study)
    assert main([str(study), "--ray", "--workers", "2", "--out", str(out)]) == 0
    watcher.join(timeout=5)
    printed = capsys.readouterr().out
    assert killed, "no Ray task was running after the first checkpoints: the study finished before the kill"
    assert "restarted (attempt 2): its runs resume from their last checkpoints" in printed, printed
    assert_same_study(out, local_run)


def test_a_run_whose_worker_died_before_its_first_checkpoint_starts_over_without_its_rows(local_run, ray_instance,
                                                                                         tmp_path):
    out = tmp_path / "study"
    shutil.copytree(local_run, out)
    # What a worker killed in its first round leaves: rows, no checkpoint (paper-s2 finished).
    (out / "paper-s1" / "checkpoints" / "state.pt").unlink()
    (out / "paper-s1" / "eval.json").unlink()
    assert main(["--resume", str(out), "--ray", "--workers", "2"]) == 0
    assert [r["episode"] for r in rows(out / "paper-s1" / "episodes.csv")] == ["0", "1", "2", "3"]
    assert_same_study(out, local_run)


def test_ctrl_c_stops_the_tasks_at_a_checkpoint_and_resume_on_ray_ends_alike(long_study, ray_instance,
                                                                           tmp_path, capsys):
    study, local_run = long_study
    out = tmp_path / "study"

    def ctrl_c() -> bool:
        os.kill(os.getpid(), signal.SIGINT)  # what a terminal's Ctrl-C sends the parent
        return True

    watcher = at_checkpoint(out, any, ctrl_c)
    assert main([str(study), "--ray", "--workers", "2", "--out", str(out)]) == 130
    watcher.join(timeout=5)
    assert "every run checkpointed" in capsys.readouterr().out
    done = [episodes_done(out / run) for run in RUNS]
    assert max(done) >= 1 and min(done) < LONG_EPISODES, done  # stopped mid-study, at a checkpoint
    for run, n in zip(RUNS, done, strict=True):
        csv_file = out / run / "episodes.csv"
        assert (len(rows(csv_file)) if csv_file.exists() else 0) == n  # no row past the checkpoint
    assert main(["--resume", str(out), "--ray", "--workers", "2"]) == 0
    assert_same_study(out, local_run)


@pytest.mark.parametrize(("args", "message"), [
    (["--ray", "smoke"], "--ray smoke: not a Ray address"),  # the study named after --ray: taken as its value
    (["smoke", "--ray", "http://head:8265/x"], "--ray http://head:8265/x: not a Ray address"),
    (["--report", "x", "--ray"], "--report trains nothing: --ray does not apply"),
    (["smoke", "--ray", "127.0.0.1:1"], "--ray 127.0.0.1:1: nothing answers at 127.0.0.1:1"),
])
def test_bad_ray_input_is_one_line_exit_2(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exc:
        main([*args, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "out").exists()


def test_without_ray_installed_the_error_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if it were not installed
    monkeypatch.delitem(sys.modules, "sea_lab.experiment_ray", raising=False)  # imported afresh: it imports ray
    monkeypatch.delattr(sea_lab, "experiment_ray", raising=False)
    with pytest.raises(SystemExit) as exc:
        main(["smoke", "--ray", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'ray==2.61.0'" in err, err
    assert not (tmp_path / "out").exists()
