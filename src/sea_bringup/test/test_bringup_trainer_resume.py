"""A night's worst case for the learner: the trainer SIGKILLed mid-episode under `python -m sea_bringup train`.

The real graph in simulated time (sea_sim lockstep, driver, supervisor, recorder, trainer with its
learner process): the bring-up restarts the trainer with --resume, the run finishes its episodes from
the last checkpoint, every learned episode has one whole bag, the episode that was cut is in the bags
and marked, and nothing is left running. (A recorder SIGKILL in the same run: see docs/recording.md,
"Recorder restart"; 1 of 6 runs here had the restarted recorder never record, cause not found.)
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import psutil
import pytest
import yaml

pytestmark = pytest.mark.graph

WORKSPACE = Path(__file__).resolve().parents[3]
# Six: a checkpoint waits for an idle learner, and where episodes come faster than updates (a fast
# machine: 3 s episodes at 1.3x real time, 3 s updates) the first came during the 4th episode of 4.
# 3 s episodes on a fast machine (4x real time, 0.6 s updates): the next episode's bag is always awaited
# when the learner goes idle; a checkpoint that waited for no bag awaited came only at the end (the
# trainer now checkpoints beside an awaited bag and names it in the checkpoint).
EPISODES, EPISODE_S = 6, 3.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def private_config(folder: Path) -> Path:
    """The workspace's parameter files, sim and driver on UDP ports of their own (other stands may run)."""
    folder.mkdir()
    llc, local = free_udp_port(), free_udp_port()
    ports = {"sim.yaml": {"port": llc, "driver_port": local}, "driver.yaml": {"llc_port": llc, "local_port": local}}
    for path in (WORKSPACE / "config").glob("*.yaml"):
        doc = yaml.safe_load(path.read_text())
        for node in doc.values() if path.name in ports else ():
            node["ros__parameters"].update(ports[path.name])
        (folder / path.name).write_text(yaml.safe_dump(doc, sort_keys=False))
    return folder


def node_process(bringup: psutil.Process, name: str) -> psutil.Process | None:
    """The node the bring-up started (the trainer's learner is the trainer's child, not the bring-up's)."""
    for child in bringup.children():
        try:
            if any(Path(arg).name == name for arg in child.cmdline()[:2]):
                return child
        except psutil.NoSuchProcess:
            continue
    return None


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def bagged_episodes(run: Path) -> set[int]:
    """The episode indices that have a bag (episode_NNNNN, a retry's episode_NNNNN_k included)."""
    return {int(p.name[8:13]) for p in (run / "bags").glob("episode_*") if p.name[8:13].isdigit()}


def mid_episode(run: Path) -> bool:
    """A checkpoint exists and the newest episode bag is of an episode before the last, not yet ended."""
    if not any((run / "checkpoints").glob("ckpt_*.pt")):
        return False
    started = bagged_episodes(run)
    ended = {int(r["episode"]) for r in rows(run / "episodes.csv")} if (run / "episodes.csv").is_file() else set()
    return bool(started) and max(started) not in ended and max(started) <= EPISODES - 2


@pytest.mark.timeout(900)  # a cap, not a timing: about 2 min on an idle 2-core machine
def test_a_sigkilled_trainer_is_restarted_and_resumes_the_run_to_its_end_with_every_episode_whole(
        tmp_path: Path, wait_for) -> None:
    run = tmp_path / "run"
    config = private_config(tmp_path / "config")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sea_bringup", "train", "--no-console", "--config-dir", str(config),
         "--max-restarts-per-hour", "2", "--episodes", str(EPISODES), "--episode-seconds", str(EPISODE_S),
         "--run-dir", str(run), "--ros-args", "-p", "checkpoint_every:=1"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True, env=dict(os.environ))
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    bringup = psutil.Process(proc.pid)
    killed: list[psutil.Process] = []
    try:
        # Mid-episode, with a checkpoint to resume from and an episode still owed after the one cut (on a
        # loaded machine the learner lags: a checkpoint may come only once every episode has run).
        try:
            wait_for(lambda: mid_episode(run) or proc.poll() is not None, 600,
                     "a checkpoint and an episode in progress before the last")
            assert proc.poll() is None, "the run ended before a checkpoint came with an episode still owed"
        except BaseException:
            print("".join(lines[-80:]))  # what the graph said meanwhile (shown by pytest on failure)
            raise
        trainer = wait_for(lambda: node_process(bringup, "trainer"), 30, "the trainer process")
        learners = trainer.children(recursive=True)
        trainer.send_signal(signal.SIGKILL)
        killed += [trainer, *learners]
        assert proc.wait(timeout=300) == 4, "".join(lines[-60:])  # EXIT_RESTARTED: finished after a restart
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        reader.join(5)
    out = "".join(lines)
    started = [line for line in lines if line.startswith("[bringup] trainer: ")]
    assert len(started) == 2 and f"--resume {run}" in started[1], out[-4000:]
    summary = json.loads((run / "bringup" / "summary.json").read_text())
    assert summary["restarts"] == {"trainer": 1}, summary
    # The run went on from its checkpoint to the episodes asked for, each learning episode once.
    assert sorted(p.name for p in (run / "checkpoints").glob("ckpt_*.pt"))[-1] == f"ckpt_{EPISODES:06d}.pt"
    episode_rows = rows(run / "episodes.csv")
    learned = [r for r in episode_rows if r["used_for_learning"] == "True"]
    # Indices are never used twice. Skipped: the cut one, and one that may have ended just before the kill
    # (its bag whole, no row yet: the trainer logs an episode once the recorder confirms its bag).
    # Learned by the killed trainer after its checkpoint (rolled back): run again under new indices.
    indices = [int(r["episode"]) for r in learned]
    resumes = rows(run / "resumes.csv")
    assert len(resumes) == 1, resumes
    rolled = [int(i) for i in resumes[0]["rolled_back"].split()]
    assert len(indices) == len(set(indices)) == EPISODES + len(rolled), (learned, rolled)
    skipped = set(range(max(indices) + 1)) - set(indices)
    assert 1 <= len(skipped) <= 2, (sorted(skipped), learned)
    bagged = bagged_episodes(run)
    assert skipped <= bagged, (sorted(skipped), sorted(bagged))
    # Nothing of the killed trainer lives on (its learner process included).
    for p in killed:
        wait_for(lambda p=p: not p.is_running() or p.status() == psutil.STATUS_ZOMBIE, 30, f"{p.pid} gone")
    # Every bag of the run opens, the cut episode's included.
    from sea_data.bags import bag_info, find_bag_dirs

    infos = [bag_info(b) for b in find_bag_dirs([run])]
    assert all(i.complete and i.message_count > 0 for i in infos), [(i.path.name, i.problem) for i in infos]
    episodes = [i for i in infos if i.kind == "episode"]
    # Every learned episode has exactly one whole bag, holding each of its ticks; the bag of the episode
    # the trainer's death cut says it is not whole.
    for row in learned:
        whole = [i for i in episodes if i.episode == int(row["episode"]) and i.custom_data["complete"] == "true"]
        assert len(whole) == 1, [(i.path.name, i.custom_data) for i in episodes if i.episode == int(row["episode"])]
        assert whole[0].custom_data["end_event"] == "END"
        # Each of its ticks and no other (before the recorder waited for its streams to pass the END, a
        # fresh-clone CI run here had 298 of 300).
        assert whole[0].counts["/sea/force"] == int(row["steps"]), (whole[0].counts, row)
    cut = [i for i in episodes if i.custom_data["complete"] != "true"]
    assert len(cut) == 1 and len(episodes) == len(indices) + len(skipped), [i.path.name for i in episodes]
    assert any(i.custom_data.get("closed_by") == "next episode started" for i in cut), [i.custom_data for i in cut]
