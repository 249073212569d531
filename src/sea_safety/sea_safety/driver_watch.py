"""Who writes the sensor topics: a writer the supervisor has not seen before is a restarted driver.

The driver is on the motor path: after its crash nothing confirms the stand's state (its command
watchdog's and the LLC's view were lost with it), so, as after a supervisor's or an LLC's restart, the
motor stays at zero until an operator re-arms. A restarted driver is a new DDS participant, so its writer
of ``/sea/force`` has a new GID. Plain Python: the node feeds it the GIDs the ROS graph lists for the
topic (``Node.get_publishers_info_by_topic``).

Any new writer after the first counts, whatever its node's name: a second process publishing sensor data
(a bag replayed onto a live stand, a rogue) is as much a reason to stop as a restarted driver.
"""

from __future__ import annotations

from collections.abc import Iterable


class DriverWatch:
    """Remembers every writer of the sensor topic seen; ``new_writer`` says when one appears after the first."""

    def __init__(self) -> None:
        self._seen: set[bytes] = set()

    @property
    def known(self) -> bool:
        """Whether a writer has been seen yet (before that, the first one to appear is the driver)."""
        return bool(self._seen)

    def new_writer(self, gids: Iterable[bytes]) -> bool:
        """The graph lists ``gids`` now: True if one of them was never seen and an earlier one was."""
        current = {bytes(g) for g in gids}
        fresh = current - self._seen
        restarted = bool(fresh) and bool(self._seen)
        self._seen |= current
        return restarted
