"""One supervisor per domain: when another one on the DDS graph means this one must stop (no ROS).

Two rules, both plain Python; the node feeds them.
- Before it serves, a supervisor counts servers of /remote_shutoff and writers of /current_cmd on the
  graph (``LeaseWatch``): one listed past a dead node's DDS lease is a live rival.
- While it serves, every supervisor announces when it started on /safety/supervisor_start (latched);
  of two that hear each other, the later one stops (``must_give_way``). Discovery of a running graph is
  not bounded in time: on a loaded machine (CI) a second supervisor saw nothing in its 1 s look before
  serving; a fixed look cannot settle it, the announcement does, whenever it arrives. A rival's
  announcement proves it alive (a dead writer sends nothing), so no lease is waited for.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, order=True)
class SupervisorStart:
    """When a supervisor started, and which one it is.

    Attributes:
        wall_ns: its start on the wall clock (one machine: DDS on loopback) [ns].
        token: ``pid@host/random``: tells apart two started in the same nanosecond.
    """

    wall_ns: int
    token: str


def must_give_way(own: SupervisorStart, other: SupervisorStart) -> bool:
    """This supervisor heard ``other``'s start: True when it is the later of the two (it must stop)."""
    return other.token != own.token and other < own


@dataclass
class LeaseWatch:
    """Decides from graph counts over time whether a listed rival is alive.

    A rival must be listed without a break for longer than ``dead_lease_s``: a SIGKILLed supervisor
    stays listed for its DDS lease, and its respawn must not be refused for it.
    """

    dead_lease_s: float
    _present_since_s: float | None = None

    def observe(self, now_s: float, rival_present: bool) -> bool:
        """Record one look at the graph (monotonic clock, s); True when a rival is alive."""
        if not rival_present:
            self._present_since_s = None
            return False
        if self._present_since_s is None:
            self._present_since_s = now_s
        return now_s - self._present_since_s > self.dead_lease_s
