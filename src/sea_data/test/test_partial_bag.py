"""A bag writer killed by SIGKILL mid-episode leaves a partial bag that both readers open."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import yaml

from sea_cli.bag_info import format_info, summarize
from sea_data.writer import CLOSED_KEY, FLUSH_PERIOD_S

# The child writes a 100 Hz force topic, as fast as it can, and reports each message once written.
CHILD = r"""
import sys, time
from sea_data.writer import EpisodeBagWriter
from sea_data.typestore import default_typestore
ts = default_typestore()
Float64 = ts.types["std_msgs/msg/Float64"]
w = EpisodeBagWriter(sys.argv[1], custom_data={"complete": "false"})
w.open()
i = 0
while True:
    w.write("/x", 1_000_000_000 + i * 10_000_000, Float64(data=float(i)), msgtype="std_msgs/msg/Float64")
    print(i, time.monotonic(), flush=True)
    i += 1
    time.sleep(0.002)
"""


def killed_writer_bag(tmp_path: Path, run_s: float) -> tuple[Path, list[float]]:
    """A bag whose writer was SIGKILLed after writing for run_s; and when (monotonic) each message was written."""
    bag = tmp_path / "episode_00007"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(bag)], stdout=subprocess.PIPE, text=True)
    written: list[float] = []
    assert proc.stdout is not None
    for line in proc.stdout:
        written.append(float(line.split()[1]))
        if written[-1] - written[0] > run_s:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    return bag, written


def test_sigkill_mid_bag_loses_at_most_the_last_flush_period(tmp_path: Path) -> None:
    bag, written = killed_writer_bag(tmp_path, 3 * FLUSH_PERIOD_S + 1.0)

    # metadata.yaml is there from the start, marks the bag not closed and counts what was flushed.
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"][CLOSED_KEY] == "false" and meta["custom_data"]["complete"] == "false"
    summary = summarize(bag)  # `ros2 bag info`
    assert summary.partial and "Incomplete:" in format_info(summary)
    readable = summary.message_count
    assert meta["message_count"] <= readable <= len(written)
    # Every message written more than one flush period (and a margin for the kill) before the end is there.
    settled = sum(1 for t in written if t < written[-1] - FLUSH_PERIOD_S - 0.5)
    assert readable >= settled > 0, (readable, settled, len(written))
    assert [t.name for t in summary.topics] == ["/x"] and summary.topics[0].count == readable

    # Foxglove's mcap reader, record by record, up to where the file stops.
    from mcap.exceptions import EndOfFile
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    seen = 0
    try:
        with open(bag / f"{bag.name}.mcap", "rb") as f:
            for record in StreamReader(f).records:
                seen += isinstance(record, Message)
    except EndOfFile:
        pass  # no footer: the writer was killed
    assert seen == readable


def test_a_killed_writers_bag_is_closed_in_place_with_every_message_it_holds(tmp_path: Path) -> None:
    from sea_data.bags import bag_info, read_messages
    from sea_data.repair import close_partial_bag

    bag, times = killed_writer_bag(tmp_path, 2 * FLUSH_PERIOD_S + 0.5)
    written = len(times)
    readable = summarize(bag).message_count
    assert close_partial_bag(bag, idle_s=3600.0) is None  # just written to: its writer may live
    assert close_partial_bag(bag, idle_s=0.0) == readable
    info = bag_info(bag)
    assert info.complete and info.counts == {"/x": readable}, info
    assert info.custom_data["complete"] == "false"  # what the writer said of it stays
    assert info.custom_data["repaired"].endswith(f"{readable} messages kept")
    # rosbags reads it now (it did not before: no MCAP summary), every message in order.
    values = [m.data for _, _, m in read_messages(bag)]
    assert values == [float(i) for i in range(readable)] and readable <= written
    assert sorted(p.name for p in tmp_path.iterdir()) == [bag.name]  # nothing left beside it
    assert close_partial_bag(bag, idle_s=0.0) is None  # closed: nothing to do


# A recorder that ends episode 0 (flushed whole at END, still in its grace) and begins episode 1, then
# waits to be killed.
RECORDER_CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[2])
from pathlib import Path
from synthetic import synthetic_episode_messages
from sea_data.format import KNOWN_TOPICS
from sea_data.typestore import default_typestore
ts = default_typestore()
def cdr(msg):
    return bytes(ts.serialize_cdr(msg, msg.__msgtype__))
from sea_data.recorder import EpisodeRecorder, RecorderConfig
rec = EpisodeRecorder(RecorderConfig(bags_dir=Path(sys.argv[1]), topics=dict(KNOWN_TOPICS), min_free_mb=0.0,
                                     boundary_grace_s=30.0))
rec.start()
ep1 = synthetic_episode_messages(1, seconds=0.3, start_ns=2_000_000_000_000)[:-1]
for topic, _, msg in [*synthetic_episode_messages(0, seconds=0.3), *ep1]:
    rec.put(topic, cdr(msg), 0)
while not rec.stats().whole_episodes or rec.stats().queue_depth:
    time.sleep(0.05)
time.sleep(1.5)  # a flush of episode 1's bag
print("ready", flush=True)
time.sleep(3600)
"""


def test_a_restarted_recorder_closes_the_bags_its_killed_predecessor_left_open(tmp_path: Path) -> None:
    from sea_data.bags import bag_info, read_messages
    from sea_data.format import KNOWN_TOPICS
    from sea_data.recorder import EpisodeRecorder, RecorderConfig

    bags = tmp_path / "bags"
    here = str(Path(__file__).resolve().parent)
    proc = subprocess.Popen([sys.executable, "-c", RECORDER_CHILD, str(bags), here], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    opening = killed_while_opening(bags, "episode_00002")
    before = {p.name: bag_info(p) for p in bags.iterdir() if p != opening}
    assert not before["episode_00000"].complete and not before["episode_00001"].complete  # both left open
    assert before["episode_00000"].custom_data["complete"] == "true"  # whole to its END

    reports: list[tuple[str, str]] = []
    restarted = EpisodeRecorder(RecorderConfig(bags_dir=bags, topics=dict(KNOWN_TOPICS), min_free_mb=0.0),
                                on_report=lambda level, msg: reports.append((level, msg)))
    restarted.start()
    assert restarted._repairer is not None
    restarted._repairer.join(120)  # the bags were last written over REPAIR_IDLE_S ago only just now
    restarted.stop()
    after = {p.name: bag_info(p) for p in bags.iterdir()}
    assert sorted(after) == ["episode_00000", "episode_00001"], sorted(after)
    assert all(i.complete for i in after.values()), {k: i.problem for k, i in after.items()}
    whole, cut = after["episode_00000"], after["episode_00001"]
    assert whole.custom_data["complete"] == "true" and cut.custom_data["complete"] == "false"
    assert whole.counts == before["episode_00000"].counts  # nothing of the whole episode lost
    assert sum(1 for _ in read_messages(bags / "episode_00001")) == cut.message_count > 0
    assert sum("closed the bag a killed recorder left open" in msg for _, msg in reports) == 2, reports
    assert any(opening.name in msg and "removed the folder" in msg for _, msg in reports), reports


# The child dies by SIGKILL inside EpisodeBagWriter.open: its MCAP file exists, its metadata.yaml not yet.
OPENING_CHILD = r"""
import os, signal, sys
from sea_data.writer import EpisodeBagWriter
EpisodeBagWriter._write_metadata_yaml = lambda self: os.kill(os.getpid(), signal.SIGKILL)
EpisodeBagWriter(sys.argv[1]).open()
"""


def killed_while_opening(bags: Path, name: str) -> Path:
    """The folder a writer SIGKILLed while opening bags/name left (the one new folder in bags)."""
    bags.mkdir(parents=True, exist_ok=True)
    before = set(bags.iterdir())
    proc = subprocess.run([sys.executable, "-c", OPENING_CHILD, str(bags / name)], timeout=60)
    assert proc.returncode == -signal.SIGKILL
    (left,) = set(bags.iterdir()) - before
    return left


def test_a_writer_killed_while_opening_leaves_no_bag_without_its_metadata(tmp_path: Path) -> None:
    from sea_data.reader import find_bag_dirs
    from sea_data.repair import remove_unopened_bags
    from sea_data.writer import OPENING_PREFIX

    bags = tmp_path / "bags"
    left = killed_while_opening(bags, "episode_00003")
    # Not at the bag's name: a hidden staging folder, which holds the MCAP file and is no bag.
    assert not (bags / "episode_00003").exists()
    assert left.name.startswith(OPENING_PREFIX + "episode_00003") and list(left.rglob("*.mcap"))
    assert find_bag_dirs([bags]) == []
    assert remove_unopened_bags(bags, idle_s=3600.0) == []  # maybe its writer is alive: left alone
    assert remove_unopened_bags(bags, idle_s=0.0) == [left.name]
    assert list(bags.iterdir()) == []


def test_remove_unopened_bags_removes_only_folders_without_metadata_or_a_message(tmp_path: Path) -> None:
    from sea_data.repair import remove_unopened_bags
    from sea_data.typestore import default_typestore
    from sea_data.writer import EpisodeBagWriter

    float64 = default_typestore().types["std_msgs/msg/Float64"]

    def bag(name: str, messages: int, metadata: bool) -> Path:
        writer = EpisodeBagWriter(tmp_path / name)
        writer.open()
        for i in range(messages):
            writer.write("/x", 1_000 + i, float64(data=float(i)), msgtype="std_msgs/msg/Float64")
        writer.flush()
        if not metadata:  # what a writer that made its folder in place and died before metadata.yaml left
            (tmp_path / name / "metadata.yaml").unlink()
        return tmp_path / name

    bag("empty_no_metadata", 0, metadata=False)
    bag("messages_no_metadata", 3, metadata=False)  # its messages are data: kept for a repair by hand
    bag("empty_partial", 0, metadata=True)  # a partial bag with its metadata.yaml: close_partial_bag's
    (tmp_path / "not_a_bag").mkdir()
    assert remove_unopened_bags(tmp_path, idle_s=0.0) == ["empty_no_metadata"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty_partial", "messages_no_metadata", "not_a_bag"]
