"""The recorder's side of an episode, as the control loop sees it (no ROS here).

With wait_for_recorder an episode starts only while the recorder records (``RecorderGate``, from its
/diagnostics heartbeats), and an ended one is learned from only once the recorder names its bag whole
(``BagConfirmations``; the names: ``whole_key``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sea_common import topics

RECORDER_NODE = "recorder"
RECORDER_HARDWARE_ID = "recorder"  # its DiagnosticStatus
# What a bag needs from the start of an episode: its events, F_d and F (wait_for_recorder).
RECORDED_FROM_THE_START = (topics.EPISODE.name, topics.DESIRED_FORCE.name, topics.FORCE.name)


class RecorderGate:
    """Whether the recorder records now, from its /diagnostics heartbeats.

    Gone: no heartbeat for ``silence_s`` of ROS time; not recording: it says so (disk almost full,
    a disk error); restarted: another ``instance`` than at the episode's start (the bag of the
    episode in flight would lack its beginning).
    """

    def __init__(self, silence_s: float) -> None:
        self.silence_ns = int(silence_s * 1e9)
        self._instance = ""
        self._recording = False
        self._message = ""
        self._beat_ns: int | None = None
        self._episode_instance = ""
        self._waiting_for = ""
        self._whole: frozenset[str] = frozenset()
        self._never_whole: frozenset[str] = frozenset()

    def heartbeat(self, values: dict[str, str], stamp_ns: int, message: str) -> None:
        """One DiagnosticStatus of the recorder: its values (instance, recording, whole_episodes,
        never_whole_episodes), stamp and message."""
        self._instance = values.get("instance", "")
        self._recording = values.get("recording", "false") == "true"
        self._message = message
        self._beat_ns = stamp_ns
        self._whole = frozenset(k for k in values.get("whole_episodes", "").split(",") if k)
        self._never_whole = frozenset(k for k in values.get("never_whole_episodes", "").split(",") if k)

    def whole(self, key: str) -> bool:
        """The recorder's last heartbeat names this episode's bag whole (key: ``whole_key``)."""
        return key in self._whole

    def never_whole(self, key: str) -> bool:
        """The recorder's last heartbeat says this episode's bag will never be whole (it lacks the beginning)."""
        return key in self._never_whole

    @property
    def instance(self) -> str:
        """The id of the recorder's life in its last heartbeat ("" before one)."""
        return self._instance

    @property
    def recording(self) -> bool:
        """Its last heartbeat says it records (waiting or writing); False before one."""
        return self._beat_ns is not None and self._recording

    def episode_started(self) -> None:
        self._episode_instance = self._instance

    def problem(self, now_ns: int, in_episode: bool) -> str:
        """"" while the recorder records; else what is wrong, for the log and the ABORT event."""
        if self._beat_ns is None:
            return "not reporting yet"
        if now_ns - self._beat_ns > self.silence_ns:
            return f"silent for {(now_ns - self._beat_ns) / 1e9:.1f} s"
        if not self._recording:
            return f"not recording ({self._message})"
        if in_episode and self._instance != self._episode_instance:
            return "restarted"
        return ""

    def note_waiting(self, problem: str, logger: Any) -> None:
        """Log once why episodes wait for the recorder."""
        if not self._waiting_for:
            text = f"no episode starts until the recorder records: {problem}"
            if self._beat_ns is None:  # the start-up, not a fault
                logger.info(text)
            else:
                logger.warning(text)
        self._waiting_for = problem

    def note_waiting_over(self, logger: Any) -> None:
        if self._waiting_for:
            logger.info("the recorder records again: episodes go on")
        self._waiting_for = ""


def whole_key(run_id: str, episode: int, start_ns: int) -> str:
    """An episode as the recorder names its whole bag (sea_data.recorder.whole_key; no import of sea_data
    here: the agent does not depend on the recorder's package)."""
    return f"{run_id}:{episode}:{start_ns or 0}"


@dataclass
class AwaitedBag:
    """An ended episode waiting for the recorder to name its bag whole before it is learned from."""

    key: str
    deadline_ns: int
    instance: str  # the recorder's life when the episode ended
    commit: Callable[[], None]
    refuse: Callable[[str], None]


class BagConfirmations:
    """Ended episodes held until the recorder confirms their bags.

    ``settle`` commits each episode the gate names whole, in the order they ended, and refuses one that
    cannot become whole any more: the recorder says so (the bag lacks its beginning), it restarted (a new
    life names only the whole bags it found on disk) or stopped recording (it drops what comes), or its
    time ran out.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_ns = int(timeout_s * 1e9)
        self.awaited: list[AwaitedBag] = []

    def expect(self, key: str, now_ns: int, instance: str, commit: Callable[[], None],
               refuse: Callable[[str], None]) -> None:
        self.awaited.append(AwaitedBag(key, now_ns + self.timeout_ns, instance, commit, refuse))

    def settle(self, gate: RecorderGate, now_ns: int) -> None:
        for bag in list(self.awaited):
            why = ""
            if gate.whole(bag.key):
                self.awaited.remove(bag)
                bag.commit()
                continue
            if gate.never_whole(bag.key):
                why = "the recorder says its bag will never be whole (recorded from after the episode's start)"
            elif gate.instance and bag.instance and gate.instance != bag.instance:
                why = "the recorder restarted before it had the bag whole"
            elif gate.instance and not gate.recording:
                why = "the recorder stopped recording before it had the bag whole"
            elif now_ns > bag.deadline_ns:
                why = f"the recorder did not name its bag whole within {self.timeout_ns / 1e9:g} s"
            if why:
                self.awaited.remove(bag)
                bag.refuse(why)
