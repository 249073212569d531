"""One supervisor per domain: when another one on the DDS graph means this one must stop (no ROS).

Two rules, both plain Python; the node feeds them.
- Before it serves, a supervisor counts servers of /remote_shutoff and writers of /current_cmd on the
  graph (``LeaseWatch``): one listed past a dead node's DDS lease is a live rival.
- While it serves, every supervisor announces when it started on /safety/supervisor_start (latched);
  of two that hear each other, the later one stops (``must_give_way``). Discovery of a running graph is
  not bounded in time: on a loaded machine (CI) a second supervisor saw nothing in its 1 s look before
  serving; a fixed look cannot settle it, the announcement does, whenever it arrives. A rival's
  announcement proves it alive (a dead writer sends nothing), so no lease is waited for. An announcement
  is any writer's word, though: the later one gives way only while the graph also lists a second server
  of /remote_shutoff and the earlier one goes on announcing (``ElderWatch``), so a stray or forged one
  stops nothing.
"""

from __future__ import annotations

import enum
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


class Verdict(enum.Enum):
    """What ``ElderWatch.decide`` tells the supervisor to do."""

    SERVE = "serve"  # no earlier supervisor heard (or it fell silent)
    GIVE_WAY = "give way"  # an earlier one announces and serves: stop (status 2)
    UNLISTED = "unlisted"  # an earlier one announces, but no second server is listed: serve, say so
    FORGOTTEN = "forgotten"  # the earlier one was not heard for silent_s: serve (said once)


@dataclass
class ElderWatch:
    """The earliest supervisor heard that started before this one, and whether to give way to it.

    Args:
        own: this supervisor's start.
        silent_s: an earlier one not heard for this long is gone (it announces every second) [s].
    """

    own: SupervisorStart
    silent_s: float
    elder: SupervisorStart | None = None
    _heard_s: float = 0.0

    def heard(self, other: SupervisorStart, now_s: float) -> None:
        """An announcement on the monotonic clock (s); this one's own and later ones are ignored."""
        if must_give_way(self.own, other) and (self.elder is None or other <= self.elder):
            self.elder, self._heard_s = other, now_s

    def decide(self, now_s: float, servers: int) -> Verdict:
        """``servers``: servers of /remote_shutoff on the graph, this supervisor's own included."""
        if self.elder is None:
            return Verdict.SERVE
        if now_s - self._heard_s > self.silent_s:
            self.elder = None
            return Verdict.FORGOTTEN
        return Verdict.GIVE_WAY if servers >= 2 else Verdict.UNLISTED
