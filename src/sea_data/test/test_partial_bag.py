"""A bag writer killed by SIGKILL mid-episode leaves a partial bag that both readers open."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import yaml

from sea_bringup.cli.bag_info import format_info, summarize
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


def test_sigkill_mid_bag_loses_at_most_the_last_flush_period(tmp_path: Path) -> None:
    bag = tmp_path / "episode_00007"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(bag)], stdout=subprocess.PIPE, text=True)
    written: list[float] = []
    assert proc.stdout is not None
    for line in proc.stdout:
        written.append(float(line.split()[1]))
        if written[-1] - written[0] > 3 * FLUSH_PERIOD_S + 1.0:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)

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
