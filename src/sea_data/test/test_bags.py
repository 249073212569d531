"""Episode bags: typestore, write-then-read round trip with both readers, and the recorder's bag logic."""

from __future__ import annotations

import copy
import errno
import json
import shutil
import struct
import tempfile
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from synthetic import synthetic_episode_messages

from sea_data import boundary as boundary_module
from sea_data import disk_guard as disk_guard_module
from sea_data.bags import (
    EPISODE_TOPIC,
    EVENT_ABORT,
    EVENT_END,
    EVENT_PAUSE,
    EVENT_START,
    KNOWN_TOPICS,
    BagError,
    EpisodeBagWriter,
    EpisodeRecorder,
    RecorderConfig,
    RecorderState,
    bag_info,
    default_typestore,
    find_bag_dirs,
    header_stamp_ns,
    list_bags,
    llc_seq_of,
    make_typestore,
    read_messages,
    read_topics,
    sea_msgs_share,
)

TS = default_typestore()
SOURCE_SEA_MSGS = Path(__file__).resolve().parents[2] / "sea_msgs"


def cdr(msg: object) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))  # type: ignore[attr-defined]


def mcap_messages(bag: Path) -> list[tuple[str, int, object]]:
    """(topic, log_time_ns, decoded) of a bag, with Foxglove's mcap + mcap-ros2-support only."""
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, m.log_time, dec) for _, ch, m, dec in reader.iter_decoded_messages()]


def mcap_rosbag2_metadata(bag: Path) -> dict[str, str]:
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as f:
        reader = make_reader(f)
        return {md.name: md.metadata["serialized_metadata"] for md in reader.iter_metadata()}


# ---- typestore ----------------------------------------------------------------------


def installed_hashes() -> dict[str, str]:
    """RIHS01 hashes rosidl computed for sea_msgs at build time (share/sea_msgs/*/*.json)."""
    hashes: dict[str, str] = {}
    for path in sorted(sea_msgs_share().glob("*/*.json")):
        for entry in json.loads(path.read_text())["type_hashes"]:
            if entry["type_name"].startswith("sea_msgs/") and not entry["type_name"].endswith("_Event"):
                hashes[entry["type_name"]] = entry["hash_string"]
    return hashes


def test_installed_definitions_are_found() -> None:
    share = sea_msgs_share()
    assert sorted(p.stem for p in (share / "msg").glob("*.msg")) == [
        "CurrentCommand", "EpisodeEvent", "ForceStamped", "JointDerivatives", "PlantTruth", "SafetyStatus"]


@pytest.mark.parametrize("share", [None, SOURCE_SEA_MSGS], ids=["installed", "source-tree"])
def test_typestore_hashes_match_rosidl(share: Path | None) -> None:
    # Same RIHS01 as the generated code: the bag's type_description_hash matches what a
    # live Jazzy graph offers, so rosbag2 and Foxglove accept the embedded definitions.
    store = make_typestore(share)
    expected = installed_hashes()
    messages = [name for name in expected if "/msg/" in name]
    assert len(messages) == 6
    services = [name for name in expected if "/srv/" in name and name.endswith(("_Request", "_Response"))]
    assert sorted(services) == ["sea_msgs/srv/Rearm_Request", "sea_msgs/srv/Rearm_Response"]
    for name in messages + services:
        assert store.hash_rihs01(name) == expected[name], name


def test_typestore_constants_and_standard_types() -> None:
    consts = dict((name, value) for name, _, value in TS.fielddefs["sea_msgs/msg/EpisodeEvent"][0])
    assert consts["EVENT_START"] == EVENT_START and consts["EVENT_ABORT"] == EVENT_ABORT
    for spec in KNOWN_TOPICS.values():
        assert spec.msgtype in TS.fielddefs


def test_bad_srv_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "msg").mkdir()
    (tmp_path / "srv").mkdir()
    (tmp_path / "msg" / "A.msg").write_text("int32 x\n")
    (tmp_path / "srv" / "B.srv").write_text("int32 x\n")
    with pytest.raises(BagError, match=r"B\.srv"):
        make_typestore(tmp_path)


# ---- header stamps from raw CDR -------------------------------------------------------


@given(sec=st.integers(0, 2**31 - 1), nanosec=st.integers(0, 999_999_999))
def test_header_stamp_from_cdr_matches_the_message(sec: int, nanosec: int) -> None:
    types = TS.types
    msg = types["sea_msgs/msg/ForceStamped"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id="x" * (sec % 7)),
        llc_seq=1, force_n=2.0)
    expected = None if sec == 0 and nanosec == 0 else sec * 1_000_000_000 + nanosec
    assert header_stamp_ns(cdr(msg)) == expected
    big_endian = b"\x00\x00\x00\x00" + struct.pack(">iI", sec, nanosec)
    assert header_stamp_ns(big_endian) == expected


@pytest.mark.parametrize("data", [
    b"", b"\x00\x01\x00\x00\x01", b"\x00\x01\x00\x00" + struct.pack("<iI", -1, 5),
    b"\x00\x01\x00\x00" + struct.pack("<iI", 1, 2_000_000_000)])
def test_header_stamp_of_short_or_invalid_data_is_none(data: bytes) -> None:
    assert header_stamp_ns(data) is None


# ---- write then read -------------------------------------------------------------------


@pytest.fixture(scope="module")
def episode_messages() -> list[tuple[str, int, object]]:
    return synthetic_episode_messages(7, trajectory="sine 0.20 Hz", seconds=1.5, seed=3, policy_version=12,
                                      safety_states=[(0.0, 1), (0.5, 2), (0.7, 1)])


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_round_trip_with_rosbags_and_mcap_readers(tmp_path: Path, compression: str,
                                                  episode_messages: list[tuple[str, int, object]]) -> None:
    bag = tmp_path / "episode_00007"
    custom = {"episode": "7", "frequency_hz": "0.2", "seed": "3", "policy_version": "12",
              "config_hash": "abc", "git_revision": "deadbeef"}
    with EpisodeBagWriter(bag, custom_data=custom, compression=compression) as writer:
        for topic, stamp, msg in episode_messages:
            writer.write(topic, stamp, msg)
    sent = Counter(topic for topic, _, _ in episode_messages)
    assert len(sent) == 9  # every default topic

    info = bag_info(bag)
    assert info.complete and info.problem == ""
    assert info.counts == dict(sent)
    assert info.custom_data == custom
    assert info.types["/agent/episode"] == "sea_msgs/msg/EpisodeEvent"
    assert info.start_ns == min(s for _, s, _ in episode_messages)

    # rosbags, with no typestore of ours: the definitions embedded in the bag decode it.
    with AnyReader([bag]) as reader:
        got = [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
    assert Counter(t for t, _, _ in got) == sent
    assert qos["/safety/status"].durability.name == "TRANSIENT_LOCAL"
    assert qos["/joint_states"].durability.name == "VOLATILE"
    by_topic = {topic: [(s, m) for t, s, m in got if t == topic] for topic in sent}
    forces = [m.force_n for _, m in by_topic["/sea/force"]]
    assert forces == [m.force_n for t, _, m in episode_messages if t == "/sea/force"]
    stamps = sorted(s for t, s, _ in episode_messages if t == "/sea/force")
    assert [s for s, _ in by_topic["/sea/force"]] == stamps
    end = by_topic[EPISODE_TOPIC][-1][1]
    assert end.event == EVENT_END and end.policy_version == 12 and end.episode_reward < 0

    # Foxglove's reader: only the MCAP file and its schemas.
    decoded = mcap_messages(bag)
    assert Counter(t for t, _, _ in decoded) == sent
    mcap_forces = [m.force_n for t, _, m in sorted(decoded, key=lambda x: x[1]) if t == "/sea/force"]
    assert mcap_forces == forces
    joint = next(m for t, _, m in decoded if t == "/joint_states")
    assert list(joint.name) == ["sea_joint"] and len(joint.position) == 1
    status = [m for t, _, m in decoded if t == "/safety/status"]
    assert [s.state for s in status] == [1, 2, 1]
    meta = mcap_rosbag2_metadata(bag)
    assert "git_revision: deadbeef" in meta["rosbag2"]


def test_raw_bytes_from_rclpy_are_written_as_is(tmp_path: Path) -> None:
    from rclpy.serialization import serialize_message

    from sea_msgs.msg import CurrentCommand

    msg = CurrentCommand(llc_seq=40, source=CurrentCommand.SOURCE_AGENT, current_a=0.5, requested_a=0.6,
                         limit=CurrentCommand.LIMIT_SATURATION, motor_enable=True, policy_version=3)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 5, 7
    data = serialize_message(msg)
    with EpisodeBagWriter(tmp_path / "b") as writer:
        writer.write_raw("/agent/current_cmd", header_stamp_ns(data), data)
    ((topic, stamp, got),) = list(read_messages(tmp_path / "b"))
    assert (topic, stamp) == ("/agent/current_cmd", 5_000_000_007)
    assert (got.llc_seq, got.current_a, got.requested_a) == (40, 0.5, 0.6)
    assert (got.limit, got.policy_version) == (1, 3)
    ((_, _, dec),) = mcap_messages(tmp_path / "b")
    assert dec.requested_a == 0.6 and dec.motor_enable is True


def test_writer_refuses_existing_folder_and_unknown_topic_type(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    with pytest.raises(BagError, match="exists already"):
        EpisodeBagWriter(tmp_path / "b").open()
    with EpisodeBagWriter(tmp_path / "c") as writer, pytest.raises(BagError, match="no known type"):
        writer.write_raw("/unknown", 1, b"\x00\x01\x00\x00")
    with EpisodeBagWriter(tmp_path / "d") as writer, pytest.raises(BagError, match="not in the typestore"):
        writer.write_raw("/other", 1, b"\x00\x01\x00\x00", msgtype="nope/msg/Nope")
    with pytest.raises(BagError, match="compression"):
        EpisodeBagWriter(tmp_path / "e", compression="lz4")


def test_writer_keeps_what_was_written_when_the_caller_fails(tmp_path: Path) -> None:
    msgs = synthetic_episode_messages(0, seconds=0.1)
    with pytest.raises(RuntimeError), EpisodeBagWriter(tmp_path / "b") as writer:
        for topic, stamp, msg in msgs[:10]:
            writer.write(topic, stamp, msg)
        raise RuntimeError("caller bug")
    assert bag_info(tmp_path / "b").message_count == 10
    assert len(mcap_messages(tmp_path / "b")) == 10


def test_unclosed_bag_is_reported_incomplete(tmp_path: Path) -> None:
    writer = EpisodeBagWriter(tmp_path / "episode_00003")
    writer.open()
    for topic, stamp, msg in synthetic_episode_messages(3, seconds=0.1):
        writer.write(topic, stamp, msg)
    info = bag_info(tmp_path / "episode_00003")  # as after a SIGKILL: no metadata.yaml
    assert not info.complete and "never closed" in info.problem
    with pytest.raises(BagError, match="cannot read bag"):
        list(read_messages(tmp_path / "episode_00003"))
    writer.abort()


def test_find_bag_dirs_accepts_run_bags_and_bag_folders(tmp_path: Path) -> None:
    for name in ("episode_00010", "episode_00002", "between_00000"):
        with EpisodeBagWriter(tmp_path / "run" / "bags" / name) as writer:
            writer.write("/sea/force", 1, synthetic_episode_messages(0, seconds=0.02)[2][2])
    run = tmp_path / "run"
    names = [p.name for p in find_bag_dirs([run])]
    assert names == ["episode_00002", "episode_00010", "between_00000"]
    assert find_bag_dirs([run / "bags"]) == find_bag_dirs([run])
    assert [p.name for p in find_bag_dirs([run / "bags" / "episode_00010"])] == ["episode_00010"]
    with pytest.raises(BagError, match="does not exist"):
        find_bag_dirs([tmp_path / "nope"])


# ---- the recorder's bag logic -------------------------------------------------------------


def make_recorder(bags_dir: Path | None, reports: list[tuple[str, str]] | None = None,
                  **overrides: object) -> EpisodeRecorder:
    options: dict[str, object] = {"min_free_mb": 0.0, **overrides}
    config = RecorderConfig(bags_dir=bags_dir, topics=dict(KNOWN_TOPICS),
                            base_metadata={"config_hash": "c0ffee", "git_revision": "rev1"},
                            **options)  # type: ignore[arg-type]
    sink = reports if reports is not None else []
    recorder = EpisodeRecorder(config, on_report=lambda level, msg: sink.append((level, msg)))
    return recorder


def feed(recorder: EpisodeRecorder, messages: list[tuple[str, int, object]]) -> Counter[str]:
    for topic, _, msg in messages:
        assert recorder.put(topic, cdr(msg), 0)
    return Counter(topic for topic, _, _ in messages)


def data_only(messages: list[tuple[str, int, object]]) -> list[tuple[str, int, object]]:
    return [m for m in messages if m[0] != EPISODE_TOPIC]


def test_recorder_writes_one_bag_per_episode_with_metadata(tmp_path: Path) -> None:
    bags_dir = tmp_path / "run" / "bags"
    recorder = make_recorder(bags_dir)
    recorder.start()
    ep0 = synthetic_episode_messages(0, seconds=0.5, seed=11, policy_version=1, trajectory="sine 0.10 Hz",
                                     learning={"entropy": 1.2, "approx_kl": 0.01, "lr": 5e-5},
                                     learning_event=False)
    gap = data_only(synthetic_episode_messages(0, seconds=0.2, start_ns=2_000_000_000_000))
    ep1 = synthetic_episode_messages(1, seconds=0.3, seed=12, policy_version=2,
                                     trajectory="chirp 0.05-0.35 Hz", start_ns=3_000_000_000_000)
    sent = feed(recorder, ep0) + feed(recorder, gap) + feed(recorder, ep1)
    recorder.stop()

    infos = {i.path.name: i for i in list_bags(bags_dir)}
    assert sorted(infos) == ["between_00000", "episode_00000", "episode_00001"]
    e0, e1, between = infos["episode_00000"], infos["episode_00001"], infos["between_00000"]
    assert e0.counts == dict(Counter(t for t, _, _ in ep0))
    assert e1.counts == dict(Counter(t for t, _, _ in ep1))
    assert between.counts == dict(Counter(t for t, _, _ in gap))
    assert e0.custom_data["kind"] == "episode" and e0.custom_data["complete"] == "true"
    meta = e0.custom_data
    assert (meta["episode"], meta["seed"], meta["policy_version"]) == ("0", "11", "1")
    assert float(e0.custom_data["frequency_hz"]) == pytest.approx(0.1)
    assert e0.custom_data["config_hash"] == "c0ffee" and e0.custom_data["git_revision"] == "rev1"
    assert e0.custom_data["end_event"] == "END" and e0.custom_data["end_reason"] == "truncated"
    assert e0.custom_data["used_for_learning"] == "true"  # from END: the START says false
    summary = json.loads(e0.custom_data["summary"])
    assert summary["approx_kl"] == 0.01 and summary["lr"] == 5e-5 and summary["steps"] == 50
    assert e1.custom_data["trajectory"] == "chirp 0.05-0.35 Hz"
    assert between.custom_data["kind"] == "between" and between.custom_data["after_episode"] == "0"
    assert between.custom_data["closed_by"] == "episode started"
    # START first and END last in the episode's bag; stamps are the headers' stamps.
    events = [(s, m) for t, s, m in read_messages(bags_dir / "episode_00001") if t == EPISODE_TOPIC]
    assert [m.event for _, m in events] == [EVENT_START, EVENT_END]
    assert [s for s, _ in events] == [s for t, s, _ in ep1 if t == EPISODE_TOPIC]
    stats = recorder.stats()
    assert stats.state is RecorderState.STOPPED and stats.bags_closed == 3
    for topic, n in sent.items():
        counts = stats.counts[topic]
        assert (counts.received, counts.written, counts.dropped) == (n, n, 0)


def test_start_without_end_closes_the_bag_as_incomplete(tmp_path: Path) -> None:
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path, reports)
    recorder.start()
    ep0 = synthetic_episode_messages(0, seconds=0.2)[:-1]  # no END: the trainer died, say
    ep1 = synthetic_episode_messages(1, seconds=0.2, start_ns=2_000_000_000_000)
    feed(recorder, ep0)
    feed(recorder, ep1)
    recorder.stop()
    e0 = bag_info(tmp_path / "episode_00000")
    assert e0.complete and e0.custom_data["complete"] == "false"
    assert e0.custom_data["closed_by"] == "next episode started"
    assert bag_info(tmp_path / "episode_00001").custom_data["complete"] == "true"
    assert any(level == "warn" and "episode_00000" in msg for level, msg in reports)


def test_stop_mid_episode_finalizes_the_bag(tmp_path: Path) -> None:
    recorder = make_recorder(tmp_path)
    recorder.start()
    ep = synthetic_episode_messages(4, seconds=0.3)[:-1]
    sent = feed(recorder, ep)
    recorder.stop()
    info = bag_info(tmp_path / "episode_00004")
    assert info.counts == dict(sent)
    assert info.custom_data["closed_by"] == "recorder stopped" and info.custom_data["complete"] == "false"
    assert Counter(t for t, _, _ in mcap_messages(tmp_path / "episode_00004")) == sent


def test_pause_resume_and_abort_stay_in_the_episode_bag(tmp_path: Path) -> None:
    recorder = make_recorder(tmp_path)
    recorder.start()
    ep = synthetic_episode_messages(2, seconds=0.3)
    start, *ticks, end = ep
    pause = copy.deepcopy(end[2])
    pause.event = EVENT_PAUSE
    _restamp(pause, ticks[50][1])  # stamped when it happened, mid-episode
    abort = end[2]
    abort.event, abort.end_reason = EVENT_ABORT, "aborted: remote shutoff"
    feed(recorder, [start, *ticks[:50], (EPISODE_TOPIC, 0, pause), *ticks[50:], (EPISODE_TOPIC, 0, abort)])
    recorder.stop()
    info = bag_info(tmp_path / "episode_00002")
    assert info.counts[EPISODE_TOPIC] == 3
    assert info.custom_data["end_event"] == "ABORT" and info.custom_data["complete"] == "true"
    assert info.custom_data["end_reason"] == "aborted: remote shutoff"
    assert list(tmp_path.iterdir()) == [tmp_path / "episode_00002"]


def test_record_between_off_skips_messages_outside_episodes(tmp_path: Path) -> None:
    recorder = make_recorder(tmp_path, record_between=False)
    recorder.start()
    gap = data_only(synthetic_episode_messages(0, seconds=0.1))
    ep = synthetic_episode_messages(0, seconds=0.1, start_ns=2_000_000_000_000)
    gap_after = data_only(synthetic_episode_messages(0, seconds=0.1, start_ns=3_000_000_000_000))
    feed(recorder, gap + ep + gap_after)
    recorder.stop()
    assert [p.name for p in tmp_path.iterdir()] == ["episode_00000"]
    stats = recorder.stats()
    assert stats.counts["/sea/force"].skipped == 20 and stats.counts["/sea/force"].written == 10


def test_run_folder_from_the_first_episode_event(tmp_path: Path) -> None:
    recorder = make_recorder(None, runs_root=tmp_path)
    recorder.start()
    early = data_only(synthetic_episode_messages(0, seconds=0.1))  # before the trainer is up
    ep = synthetic_episode_messages(0, seconds=0.1, run_id="2026-01-02_run/../x", start_ns=2_000_000_000_000)
    feed(recorder, early + ep)
    recorder.stop()
    bags_dir = tmp_path / "2026-01-02_run_.._x" / "bags"  # no path separators from a run_id
    assert recorder.bags_dir == bags_dir
    assert bag_info(bags_dir / "between_00000").counts == dict(Counter(t for t, _, _ in early))
    assert bag_info(bags_dir / "episode_00000").custom_data["run_id"] == "2026-01-02_run/../x"


def test_no_episode_event_means_nothing_written_and_a_warning(tmp_path: Path) -> None:
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(None, reports, runs_root=tmp_path)
    recorder.start()
    feed(recorder, data_only(synthetic_episode_messages(0, seconds=0.05)))
    recorder.stop()
    assert list(tmp_path.iterdir()) == []
    assert recorder.stats().counts["/sea/force"].skipped == 5
    assert any(level == "warn" and "run_dir" in msg for level, msg in reports)


def test_replayed_history_after_a_restart_is_not_recorded_twice(tmp_path: Path) -> None:
    ep0 = synthetic_episode_messages(0, seconds=0.1)
    ep1 = synthetic_episode_messages(1, seconds=0.1, start_ns=2_000_000_000_000)
    first = make_recorder(tmp_path)
    first.start()
    feed(first, ep0)
    first.stop()
    # The restarted recorder gets EVENT_QOS's transient-local history (START/END of episode 0) again.
    second = make_recorder(tmp_path, record_between=False)
    second.start()
    feed(second, [ep0[0], ep0[-1], *ep1])
    second.stop()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_00000", "episode_00001"]
    assert bag_info(tmp_path / "episode_00001").custom_data["complete"] == "true"


def test_an_episode_is_named_whole_only_once_its_bag_is_whole_on_disk_and_again_after_a_restart(
        tmp_path: Path) -> None:
    from sea_data.recorder import whole_key

    named: list[tuple[str, dict[str, str], dict[str, int]]] = []

    def on_whole(key: str) -> None:  # what is on disk at the moment the trainer is told
        info = bag_info(tmp_path / "episode_00000")
        named.append((key, dict(info.custom_data), dict(info.counts)))

    config = RecorderConfig(bags_dir=tmp_path, topics=dict(KNOWN_TOPICS), min_free_mb=0.0)
    recorder = EpisodeRecorder(config, on_whole=on_whole)
    recorder.start()
    ep0 = synthetic_episode_messages(0, seconds=0.3)
    cut = synthetic_episode_messages(1, seconds=0.2, start_ns=2_000_000_000_000)[:-1]  # no END
    again = synthetic_episode_messages(0, seconds=0.2, start_ns=3_000_000_000_000)  # index 0 once more
    sent0 = feed(recorder, ep0)
    feed(recorder, cut)
    feed(recorder, again)
    recorder.stop()
    start_of = {id(msgs): next(stamp for topic, stamp, _ in msgs if topic == EPISODE_TOPIC)
                for msgs in (ep0, cut, again)}
    key0, key_again = (whole_key("synthetic", 0, start_of[id(ep0)]), whole_key("synthetic", 0, start_of[id(again)]))
    assert key0 != key_again  # a resumed run may number an episode again: the START stamp tells them apart
    assert [k for k, _, _ in named] == [key0, key_again]
    _, on_disk, counts = named[0]
    assert on_disk["complete"] == "true" and on_disk["end_event"] == "END"
    assert counts == {t: n for t, n in sent0.items()}  # every message of the episode, at the moment it was named
    assert recorder.stats().whole_episodes == (key0, key_again)
    # A restarted recorder names the whole bags it finds (the trainer may still wait for one), not the cut one.
    restarted = EpisodeRecorder(config)
    restarted.start()
    restarted.stop()
    assert sorted(restarted.stats().whole_episodes) == sorted([key0, key_again])
    assert whole_key("synthetic", 1, start_of[id(cut)]) not in restarted.stats().whole_episodes


def test_same_episode_index_again_gets_a_new_folder(tmp_path: Path) -> None:
    recorder = make_recorder(tmp_path)
    recorder.start()
    feed(recorder, synthetic_episode_messages(0, seconds=0.05))
    # The same index again (an evaluation run into the same folder, say).
    feed(recorder, synthetic_episode_messages(0, seconds=0.05, start_ns=5_000_000_000_000))
    recorder.stop()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_00000", "episode_00000_1"]


def test_malformed_episode_event_is_recorded_not_obeyed(tmp_path: Path) -> None:
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path, reports)
    recorder.start()
    assert recorder.put(EPISODE_TOPIC, b"\x00\x01\x00\x00\x05", 123)
    recorder.stop()
    (bag,) = tmp_path.iterdir()
    assert bag.name == "between_00000" and bag_info(bag).counts == {EPISODE_TOPIC: 1}
    assert any(level == "warn" and "undecodable" in msg for level, msg in reports)


def test_disk_full_stops_recording_reports_and_keeps_earlier_bags(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path, reports)
    recorder.start()
    feed(recorder, synthetic_episode_messages(0, seconds=0.2))
    wait_until(lambda: recorder.stats().bags_closed == 1)
    original = EpisodeBagWriter.write_raw
    calls = {"n": 0}

    def full_disk(self: EpisodeBagWriter, *args: object, **kwargs: object) -> None:
        calls["n"] += 1
        if calls["n"] > 30:
            raise OSError(errno.ENOSPC, "No space left on device")
        original(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(EpisodeBagWriter, "write_raw", full_disk)
    ep1 = synthetic_episode_messages(1, seconds=0.2, start_ns=2_000_000_000_000)
    for topic, _, msg in ep1:
        recorder.put(topic, cdr(msg), 0)  # never raises
    recorder.stop()
    stats = recorder.stats()
    assert stats.state is RecorderState.FAILED and "disk full" in stats.error
    assert [lvl for lvl, msg in reports if "disk full" in msg] == ["error"]  # reported once
    assert sum(c.dropped for c in stats.counts.values()) == len(ep1) - 30
    assert not recorder.put("/sea/force", b"\x00\x01\x00\x00", 0)
    e0 = bag_info(tmp_path / "episode_00000")
    assert e0.complete and e0.custom_data["complete"] == "true"
    assert len(mcap_messages(tmp_path / "episode_00000")) == e0.message_count


def test_low_free_space_pauses_recording_and_it_resumes_at_the_next_episode(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path, reports, min_free_mb=100.0)
    free = {"mb": 10_000.0}
    real_usage = shutil.disk_usage

    def usage(path: object) -> object:
        total, used, _ = real_usage(path)  # type: ignore[arg-type]
        return type("Usage", (), {"total": total, "used": used, "free": free["mb"] * 1e6})()

    monkeypatch.setattr(disk_guard_module.shutil, "disk_usage", usage)
    recorder.start()
    ep = synthetic_episode_messages(0, seconds=0.5)
    feed(recorder, ep[:100])
    wait_until(lambda: recorder.stats().counts["/sea/force"].written >= 10)
    free["mb"] = 50.0
    wait_until(lambda: recorder.stats().state is RecorderState.PAUSED, timeout_s=10.0)
    assert "disk almost full" in recorder.stats().error and "paused" in recorder.stats().error
    dropped_before = sum(c.dropped for c in recorder.stats().counts.values())
    for topic, _, msg in ep[100:150]:
        recorder.put(topic, cdr(msg), 0)  # never raises: counted as dropped
    wait_until(lambda: sum(c.dropped for c in recorder.stats().counts.values()) >= dropped_before + 50)
    # Space comes back, but not above the margin: still paused.
    free["mb"] = 100.0 + disk_guard_module.RESUME_MARGIN_MB - 1.0
    feed_until = synthetic_episode_messages(9, seconds=0.05, start_ns=1_500_000_000_000)
    for topic, _, msg in feed_until:
        recorder.put(topic, cdr(msg), 0)
    wait_until(lambda: sum(c.dropped for c in recorder.stats().counts.values())
               >= dropped_before + 50 + len(feed_until))
    assert recorder.stats().state is RecorderState.PAUSED
    # Back above the margin: the rest of episode 0 is not recorded, episode 1 is, whole.
    free["mb"] = 10_000.0
    wait_until(lambda: recorder.stats().state is not RecorderState.PAUSED, timeout_s=10.0)
    for topic, _, msg in ep[150:]:
        recorder.put(topic, cdr(msg), 0)
    ep1 = synthetic_episode_messages(1, seconds=0.3, start_ns=2_000_000_000_000)
    feed(recorder, ep1)
    recorder.stop()
    info = bag_info(tmp_path / "episode_00000")
    assert info.complete and info.custom_data["complete"] == "false"  # closed, readable, not whole
    assert info.custom_data["closed_by"] == "disk almost full"
    assert info.message_count == len(mcap_messages(tmp_path / "episode_00000")) >= 1
    one = bag_info(tmp_path / "episode_00001")
    assert one.custom_data["complete"] == "true"
    assert one.message_count == len(ep1) == len(mcap_messages(tmp_path / "episode_00001"))
    assert not (tmp_path / "episode_00009").exists()
    assert any(level == "error" and "disk almost full" in msg for level, msg in reports)
    assert any(level == "info" and "recording resumes" in msg for level, msg in reports)


def test_an_episode_recorded_from_a_late_start_is_never_complete(tmp_path: Path) -> None:
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path, reports)
    recorder.start()
    ep = synthetic_episode_messages(0, seconds=1.0)
    start = next(m for m in ep if m[0] == EPISODE_TOPIC)
    late = [m for m in ep if m[0] != EPISODE_TOPIC and m[1] >= ep[0][1] + 500_000_000]
    end = [m for m in ep if m[0] == EPISODE_TOPIC][1:]
    feed(recorder, [start, *late, *end])  # a restarted recorder: the START replayed, 0.5 s missed
    recorder.stop()
    info = bag_info(tmp_path / "episode_00000")
    assert info.custom_data["complete"] == "false" and info.custom_data.get("begun_late") == "true"
    assert info.custom_data["end_event"] == "END"
    assert any(level == "warn" and "started late" in msg for level, msg in reports)


def test_an_episode_bag_without_its_first_tick_is_never_complete(tmp_path: Path) -> None:
    # A driver restarted just before the START: its first sample never reached the recorder (the
    # trainer had it), so the bag would hold one tick fewer than the episode's steps.
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path, reports)
    recorder.start()
    ep = synthetic_episode_messages(0, seconds=1.0)
    first_tick = next(m for m in ep if m[0] == "/sea/force")
    feed(recorder, [m for m in ep if not (m[0] in ("/sea/force", "/joint_states", "/sea/joint_derivatives")
                                           and m[1] == first_tick[1])])
    recorder.stop()
    info = bag_info(tmp_path / "episode_00000")
    assert info.custom_data["complete"] == "false" and info.custom_data.get("begun_late") == "true"
    assert any(level == "warn" and "first ticks" in msg for level, msg in reports)


def test_the_recorder_names_a_bag_that_will_never_be_whole_at_its_end(tmp_path: Path) -> None:
    # The trainer learns an episode only once its bag is whole: told at the END that it never will be,
    # it reruns the episode at once instead of waiting out bag_confirm_timeout_s.
    told: list[str] = []
    config = RecorderConfig(bags_dir=tmp_path, topics=dict(KNOWN_TOPICS), min_free_mb=0.0)
    recorder = EpisodeRecorder(config, on_whole=told.append)
    recorder.start()
    ep = synthetic_episode_messages(0, seconds=1.0)
    start = next(m for m in ep if m[0] == EPISODE_TOPIC)
    late = [m for m in ep if m[0] != EPISODE_TOPIC and m[1] >= ep[0][1] + 500_000_000]
    end = [m for m in ep if m[0] == EPISODE_TOPIC][1:]
    feed(recorder, [start, *late, *end])
    recorder.stop()
    stats = recorder.stats()
    assert len(stats.never_whole_episodes) == 1 and not stats.whole_episodes
    assert told == list(stats.never_whole_episodes)  # said at once, as a whole bag is


def test_queue_overflow_is_counted_as_dropped(tmp_path: Path) -> None:
    recorder = make_recorder(tmp_path, queue_size=5)  # writer thread not started: nothing drains
    ep = synthetic_episode_messages(0, seconds=0.05)
    accepted = [recorder.put(t, cdr(m), 0) for t, _, m in ep]
    assert accepted.count(True) == 5
    stats = recorder.stats()
    assert sum(c.dropped for c in stats.counts.values()) == len(ep) - 5
    assert stats.queue_depth == 5


def test_bad_config_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="stamp_source"):
        make_recorder(tmp_path, stamp_source="sometimes")
    with pytest.raises(BagError, match="compression"):
        make_recorder(tmp_path, compression="bz2")


def test_put_from_many_threads_loses_nothing(tmp_path: Path) -> None:
    recorder = make_recorder(tmp_path)
    recorder.start()
    ep = synthetic_episode_messages(0, seconds=1.0)
    start, *ticks, end = ep
    feed(recorder, [start])
    by_topic: dict[str, list[bytes]] = {}
    for topic, _, msg in ticks:
        by_topic.setdefault(topic, []).append(cdr(msg))
    threads = [threading.Thread(target=lambda t=t, d=d: [recorder.put(t, x, 0) for x in d])
               for t, d in by_topic.items()]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    feed(recorder, [end])
    recorder.stop()
    assert bag_info(tmp_path / "episode_00000").counts == dict(Counter(t for t, _, _ in ep))


def wait_until(predicate: object, timeout_s: float = 5.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.01)
    pytest.fail("timed out")


# A stream of episode events and data in any order: every data message ends up in exactly one
# bag, every episode bag starts with its START, and complete episode bags end with their END.
EVENT_STREAM = st.lists(st.one_of(
    st.tuples(st.just("start"), st.integers(0, 3)),
    st.tuples(st.just("end"), st.integers(0, 3)),
    st.tuples(st.just("data"), st.integers(1, 5), st.integers(0, 40)),  # count, stamp offset [s]
), max_size=25)


@pytest.mark.parametrize("record_between", [False, True])
def test_data_stamped_before_the_first_start_that_comes_after_it_is_not_lost(record_between: bool) -> None:
    # Found by the property below: a START with no bag before it, then data stamped a second before it.
    # Between-time data: skipped when that time is not recorded, else in a between bag of its own.
    template = synthetic_episode_messages(0, seconds=0.05)
    force = next(m for t, _, m in template if t == "/sea/force")
    start_msg = template[0][2]
    with tempfile.TemporaryDirectory() as tmp:
        recorder = make_recorder(Path(tmp), record_between=record_between, boundary_grace_s=0.5)
        recorder.start()
        start_msg.episode, start_msg.header.stamp.sec = 0, 2
        recorder.put(EPISODE_TOPIC, cdr(start_msg), 2)
        for _ in range(2):
            _restamp(force, 1_000_000_000)
            recorder.put("/sea/force", cdr(force), 3)
        recorder.stop()
        counts = recorder.stats().counts["/sea/force"]
        assert counts.received == 2 and counts.dropped == 0
        between = [i for i in list_bags(Path(tmp)) if i.kind == "between"]
        if record_between:
            assert counts.written == 2 and len(between) == 1 and between[0].counts.get("/sea/force") == 2
            assert between[0].custom_data["after_episode"] == ""  # no episode before it
        else:
            assert counts.skipped == 2 and not between


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(stream=EVENT_STREAM, record_between=st.booleans())
# Repeated STARTs of one episode, then data stamped before, at and after them (once: received 1, written 0,
# dropped 1; data before the first START that comes after it is between-time since 222f6a2).
@example(stream=[("start", 0), ("start", 0), ("data", 1, 0)], record_between=False)
@example(stream=[("start", 0), ("start", 0), ("data", 1, 19)], record_between=True)
@example(stream=[("start", 1), ("start", 1), ("start", 1), ("data", 3, 21)], record_between=False)
def test_recorder_conserves_messages_for_any_event_order(stream: list[tuple[Any, ...]],
                                                         record_between: bool) -> None:
    template = synthetic_episode_messages(0, seconds=0.05)
    force = next(m for t, _, m in template if t == "/sea/force")
    start_msg, end_msg = template[0][2], template[-1][2]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        recorder = make_recorder(root, record_between=record_between)
        recorder.start()
        sent_data = 0
        stamp = 1
        for kind, value, *offset in stream:
            stamp += 1
            if kind == "data":
                # Stamped anywhere around the events: before, at or after the boundaries.
                _restamp(force, (stamp - 20 + offset[0]) * 1_000_000_000)
                for _ in range(value):
                    recorder.put("/sea/force", cdr(force), stamp)
                sent_data += value
                continue
            event = start_msg if kind == "start" else end_msg
            event.episode = value
            event.header.stamp.sec = stamp  # distinct starts: never taken for replayed history
            recorder.put(EPISODE_TOPIC, cdr(event), stamp)
        recorder.stop()
        stats = recorder.stats()
        counts = stats.counts.get("/sea/force")
        written_in_bags = 0
        for info in list_bags(root):
            assert info.complete
            written_in_bags += info.counts.get("/sea/force", 0)
            if info.kind == "episode":
                events = [m for _, _, m in read_messages(info.path, [EPISODE_TOPIC])]
                assert events[0].event == EVENT_START and events[0].episode == info.episode
                if info.custom_data["complete"] == "true":
                    assert events[-1].event == EVENT_END and events[-1].episode == info.episode
        if counts is None:
            assert sent_data == 0
            return
        assert counts.received == sent_data and counts.dropped == 0
        assert counts.written == written_in_bags
        assert counts.written + counts.skipped == sent_data
        if record_between:
            assert counts.skipped == 0


def test_read_topics_groups_by_topic(tmp_path: Path) -> None:
    ep = synthetic_episode_messages(0, seconds=0.1)
    with EpisodeBagWriter(tmp_path / "b") as writer:
        for topic, stamp, msg in ep:
            writer.write(topic, stamp, msg)
    grouped = read_topics(tmp_path / "b", ["/sea/force", "/agent/desired_force"])
    assert sorted(grouped) == ["/agent/desired_force", "/sea/force"]
    assert np.allclose([m.force_n for _, m in grouped["/sea/force"]],
                       [m.force_n for t, _, m in ep if t == "/sea/force"])


def test_run_metadata_overrides_and_a_failing_reader_only_warns(tmp_path: Path) -> None:
    seen: list[Path] = []

    def provenance(run: Path) -> dict[str, str]:
        seen.append(run)
        if len(seen) > 1:
            raise OSError("config.yaml unreadable")
        return {"config_hash": "from-trainer"}

    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path / "run" / "bags", reports, run_metadata=provenance)
    recorder.start()
    feed(recorder, synthetic_episode_messages(0, seconds=0.05))
    feed(recorder, synthetic_episode_messages(1, seconds=0.05, start_ns=2_000_000_000_000))
    recorder.stop()
    assert seen[0] == tmp_path / "run"
    assert bag_info(tmp_path / "run" / "bags" / "episode_00000").custom_data["config_hash"] == "from-trainer"
    second = bag_info(tmp_path / "run" / "bags" / "episode_00001")
    assert second.complete and second.custom_data["config_hash"] == "c0ffee"
    assert any(level == "warn" and "unreadable" in msg for level, msg in reports)


def _restamp(msg: object, ns: int) -> object:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)  # type: ignore[attr-defined]
    return msg


@pytest.mark.parametrize("grace_s", [5.0, 0.0], ids=["by-stamp", "by-arrival"])
def test_late_messages_go_to_the_side_of_the_boundary_they_are_stamped(tmp_path: Path, grace_s: float) -> None:
    # The last tick of episode 0 and the first of the gap, reaching the recorder in the wrong order
    # around the END event (other topics, other processes), as a busy executor may deliver them.
    recorder = make_recorder(tmp_path, boundary_grace_s=grace_s)
    recorder.start()
    start, *ticks, end = synthetic_episode_messages(0, seconds=0.2)
    forces = [m for t, _, m in ticks if t == "/sea/force"]
    late_inside, early_after = forces[-1], copy.deepcopy(forces[0])
    end_ns = header_stamp_ns(cdr(end[2]))
    assert end_ns is not None
    _restamp(early_after, end_ns + 10_000_000)
    stream = [start, *[x for x in ticks if x[2] is not late_inside], ("/sea/force", 0, early_after), end,
              ("/sea/force", 0, late_inside)]
    feed(recorder, stream)
    recorder.stop()
    episode, between = bag_info(tmp_path / "episode_00000"), bag_info(tmp_path / "between_00000")
    if grace_s:
        assert episode.counts["/sea/force"] == len(forces) and between.counts == {"/sea/force": 1}
        assert [m.force_n for _, _, m in read_messages(tmp_path / "between_00000")] == [early_after.force_n]
    else:  # arrival order: both land on the wrong side, and still each in exactly one bag
        assert episode.counts["/sea/force"] == len(forces) and between.counts == {"/sea/force": 1}
        assert [m.force_n for _, _, m in read_messages(tmp_path / "between_00000")] == [late_inside.force_n]


@given(frame_id=st.text(max_size=12), seq=st.integers(0, 2**32 - 1),
       msgtype=st.sampled_from(["sea_msgs/msg/ForceStamped", "sea_msgs/msg/CurrentCommand",
                                "sea_msgs/msg/JointDerivatives"]))
def test_llc_seq_from_cdr_matches_the_message(frame_id: str, seq: int, msgtype: str) -> None:
    types = TS.types
    header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=3, nanosec=4),
                                          frame_id=frame_id)
    template = synthetic_episode_messages(0, seconds=0.01)
    msg = copy.deepcopy(next(m for _, _, m in template if m.__msgtype__ == msgtype))
    msg.header, msg.llc_seq = header, seq
    assert llc_seq_of(cdr(msg)) == seq
    assert llc_seq_of(cdr(msg)[:12]) is None


def test_commands_go_with_the_tick_they_answer(tmp_path: Path) -> None:
    # The agent's command for the last tick is stamped when it was made, after END's stamp; it
    # answers a tick of the episode (llc_seq), so it belongs to the episode's bag.
    recorder = make_recorder(tmp_path)
    recorder.start()
    start, *ticks, end = synthetic_episode_messages(0, seconds=0.2)
    end_ns = header_stamp_ns(cdr(end[2]))
    assert end_ns is not None
    last_cmd = next(m for t, _, m in reversed(ticks) if t == "/agent/current_cmd")
    _restamp(last_cmd, end_ns + 50_000_000)
    orphan = copy.deepcopy(last_cmd)
    orphan.llc_seq = 12345  # answers no tick the recorder saw: placed by its own stamp
    feed(recorder, [start, *ticks, end, ("/agent/current_cmd", 0, orphan)])
    recorder.stop()
    assert bag_info(tmp_path / "episode_00000").counts["/agent/current_cmd"] == 20
    assert bag_info(tmp_path / "between_00000").counts == {"/agent/current_cmd": 1}


def test_a_command_before_its_tick_goes_with_the_tick_it_answers(tmp_path: Path) -> None:
    # A lagging agent's zero request for the tick just before START, stamped after START and taken
    # by the recorder before that tick's /sea/force: it belongs before the episode, not in it.
    recorder = make_recorder(tmp_path)
    recorder.start()
    start, *ticks, end = synthetic_episode_messages(0, seconds=0.2)
    first_force = next(m for t, _, m in ticks if t == "/sea/force")
    previous = copy.deepcopy(first_force)
    previous.llc_seq -= 4
    _restamp(previous, header_stamp_ns(cdr(first_force)) - 10_000_000)
    early = copy.deepcopy(previous)
    early.llc_seq -= 4
    _restamp(early, header_stamp_ns(cdr(first_force)) - 20_000_000)
    zero = copy.deepcopy(next(m for t, _, m in ticks if t == "/agent/current_cmd"))
    zero.llc_seq, zero.current_a = previous.llc_seq, 0.0
    _restamp(zero, header_stamp_ns(cdr(first_force)) + 70_000_000)  # made late
    stream = [("/sea/force", 0, early), ("/agent/current_cmd", 0, zero), ("/sea/force", 0, previous), start,
              *ticks, end]
    feed(recorder, stream)
    recorder.stop()
    assert bag_info(tmp_path / "episode_00000").counts["/agent/current_cmd"] == 20
    before = [b for b in tmp_path.iterdir() if b.name.startswith("between_")]
    assert sum(bag_info(b).counts.get("/agent/current_cmd", 0) for b in before) == 1


def test_a_message_stamped_before_its_episode_that_comes_after_the_grace_is_in_no_episode_bag(
        tmp_path: Path) -> None:
    recorder = make_recorder(tmp_path, boundary_grace_s=0.05)
    recorder.start()
    ep0 = synthetic_episode_messages(0, seconds=0.2)
    ep1 = synthetic_episode_messages(1, seconds=0.2, start_ns=2_000_000_000_000)
    late = [m for m in ep0 if m[0] == "/sea/force"][-1]  # a tick of episode 0
    feed(recorder, ep0 + ep1[:1])  # episode 1's START: episode 0's bag is closed after the grace
    wait_until(lambda: recorder.stats().bags_closed == 1)
    assert recorder.put(late[0], cdr(late[2]), 0)  # late: the busy recorder of a restart
    feed(recorder, ep1[1:])
    recorder.stop()
    one = bag_info(tmp_path / "episode_00001")
    assert one.custom_data["complete"] == "true"
    assert one.message_count == len(ep1)
    assert recorder.stats().counts["/sea/force"].dropped == 1


def backlogged_episode(late_ticks: int) -> tuple[list[Any], list[Any], list[Any], Any]:
    """Episode 0 as a recorder that fell behind takes it: (START and the early ticks, the END event,
    its last late_ticks ticks, taken after the END, and a tick after the END)."""
    messages = synthetic_episode_messages(0, seconds=0.5)
    start, *ticks, end = messages
    stamps = sorted({stamp for _, stamp, _ in ticks})
    cut = stamps[-late_ticks]
    after = copy.deepcopy(next(m for t, _, m in ticks if t == "/sea/force"))
    _restamp(after, header_stamp_ns(cdr(end[2])) + 10_000_000)  # type: ignore[operator]
    return ([start, *[m for m in ticks if m[1] < cut]], [end], [m for m in ticks if m[1] >= cut],
            ("/sea/force", 0, after))


def test_a_bag_is_named_whole_only_once_the_ticks_the_busy_recorder_took_after_its_end_are_in(
        tmp_path: Path) -> None:
    import time

    named: list[dict[str, int]] = []
    config = RecorderConfig(bags_dir=tmp_path, topics=dict(KNOWN_TOPICS), min_free_mb=0.0, boundary_grace_s=0.1)
    recorder = EpisodeRecorder(config, on_whole=lambda key: named.append(bag_info(tmp_path / "episode_00000").counts))
    recorder.start()
    early, end, late, after = backlogged_episode(late_ticks=40)
    feed(recorder, early + end)
    # The last 40 ticks come over 0.8 s, well past the grace counted from the END (0.25 s), as the
    # backlog of a loaded machine drains.
    for tick in sorted({stamp for _, stamp, _ in late}):
        feed(recorder, [m for m in late if m[1] == tick])
        time.sleep(0.02)
    assert not named  # the tick stream has not passed the END yet
    feed(recorder, [after])
    wait_until(lambda: named, 10.0)
    recorder.stop()
    sent = Counter(topic for topic, _, _ in early + end + late)
    assert named == [dict(sent)]  # named with every message of the episode on disk
    info = bag_info(tmp_path / "episode_00000")
    assert info.custom_data["complete"] == "true" and info.counts == dict(sent)
    assert bag_info(tmp_path / "between_00000").counts == {"/sea/force": 1}


def test_a_tick_stream_that_never_reaches_the_end_leaves_the_bag_not_whole(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import time

    monkeypatch.setattr(boundary_module, "PASSAGE_CAP_S", 0.3)
    reports: list[tuple[str, str]] = []
    recorder = make_recorder(tmp_path, reports, boundary_grace_s=0.2)  # silent after 0.45 s
    recorder.start()
    early, end, late, _ = backlogged_episode(late_ticks=45)
    feed(recorder, early + end)
    for tick in sorted({stamp for _, stamp, _ in late}):  # 0.45 s of ticks before the END, never one after
        feed(recorder, [m for m in late if m[1] == tick])
        time.sleep(0.01)
    wait_until(lambda: recorder.stats().bags_closed == 1, 10.0)
    recorder.stop()
    info = bag_info(tmp_path / "episode_00000")
    assert "complete" not in info.custom_data or info.custom_data["complete"] != "true", info.custom_data
    assert "did not reach the END" in info.custom_data["incomplete_reason"]
    assert not recorder.stats().whole_episodes
    assert any("not named whole" in msg for _, msg in reports), reports
