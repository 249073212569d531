"""The console's token: generated, compared in constant time, and wrong guesses rate-limited per client."""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable

TOKEN_BYTES = 24  # 192 bits (the issue asks for >= 128)
MIN_TOKEN_CHARS = 16  # a token given by the operator must be at least this long
MAX_FAILURES = 5  # wrong tokens from one client address within FAILURE_WINDOW_S ...
FAILURE_WINDOW_S = 60.0
LOCKOUT_S = 60.0  # ... lock that address out this long (every request answered 429, nothing checked)
MAX_TRACKED_CLIENTS = 10000  # a flood of addresses cannot grow the table without bound


class TokenError(ValueError):
    """An operator-given token is unusable; the message says why."""


def generate_token() -> str:
    """A new URL-safe token of TOKEN_BYTES random bytes."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def check_token_strength(token: str) -> str:
    """The token, if it is long enough and printable without spaces; raises TokenError otherwise."""
    if len(token) < MIN_TOKEN_CHARS:
        raise TokenError(f"--token must be at least {MIN_TOKEN_CHARS} characters (got {len(token)}); "
                         "leave it out to have one generated")
    if not token.isascii() or not token.isprintable() or " " in token:
        raise TokenError("--token must be printable ASCII without spaces")
    return token


class Guard:
    """Answers "may this client do this with this token?" and keeps the failure counts.

    The comparison is `hmac.compare_digest` on the UTF-8 bytes (its time does not depend on where
    the first difference is). A client address with MAX_FAILURES wrong tokens in FAILURE_WINDOW_S
    is locked out for LOCKOUT_S: even the right token is refused then, so guessing gains nothing.
    """

    def __init__(self, token: str, clock: Callable[[], float] = time.monotonic) -> None:
        self._token = token.encode()
        self._clock = clock
        self._lock = threading.Lock()
        self._failures: dict[str, deque[float]] = {}
        self._locked_until: dict[str, float] = {}

    def locked_out(self, client: str) -> float:
        """Seconds left of the client's lockout (0: not locked out)."""
        with self._lock:
            until = self._locked_until.get(client, 0.0)
            left = until - self._clock()
            if left <= 0 and client in self._locked_until:
                del self._locked_until[client]
            return max(0.0, left)

    def matches(self, candidate: str | None) -> bool:
        """Whether candidate is the token (constant time); counts nothing."""
        if candidate is None:
            return False
        return hmac.compare_digest(candidate.encode("utf-8", errors="replace"), self._token)

    def check(self, client: str, candidate: str | None) -> bool:
        """Whether candidate is the token; a wrong one counts against the client (None: no token, no count)."""
        if self.matches(candidate):
            return True
        if candidate is not None:
            self._fail(client)
        return False

    def _fail(self, client: str) -> None:
        now = self._clock()
        with self._lock:
            if len(self._failures) >= MAX_TRACKED_CLIENTS and client not in self._failures:
                self._failures.clear()  # forget the oldest picture rather than grow: lockouts stay
            times = self._failures.setdefault(client, deque())
            times.append(now)
            while times and times[0] < now - FAILURE_WINDOW_S:
                times.popleft()
            if len(times) >= MAX_FAILURES:
                self._locked_until[client] = now + LOCKOUT_S
                times.clear()
