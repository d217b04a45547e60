"""Event log: what the emulated controller received and did, with time.monotonic() stamps."""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from typing import Any, Callable, Iterable


@dataclasses.dataclass(frozen=True)
class Event:
    """One entry. ``t`` is ``time.monotonic()`` (same clock as the test process)."""

    t: float
    kind: str
    data: dict[str, Any]


class EventLog:
    """Thread-safe log bounded to ``maxlen`` events (oldest dropped: ~200 s of 500 Hz servoL).
    Kinds used by the emulator (``data`` keys in parentheses):

    * commands received over RTDE, logged when the data package arrives (``t`` = arrival), named
      after the ur_rtde method: ``servoL`` (pose, time, lookahead_time, gain), ``servoJ`` (q, …),
      ``speedL``/``speedJ`` (xd, acceleration, time), ``servoStop``/``speedStop``/``stopL``/``stopJ``
      (a), ``moveL``/``moveJ``/``moveJ_IK``/``moveL_FK`` (pose or q, speed, acceleration,
      asynchronous), ``setWatchdog`` (frequency), ``isPoseWithinSafetyLimits`` (pose),
      ``isJointsWithinSafetyLimits`` (q), ``triggerProtectiveStop``, ``stopScript``, other named
      commands with no data (``setPayload``, ``getForwardKinematics``, …), ``cmd`` (id) for ids
      without a name. Watchdog kicks and "clear" (command 0) are not logged.
    * controller: ``controller_started``, ``controller_stopped``, ``script_uploaded`` (name, bytes,
      marker), ``script_command`` (text), ``program_started`` (name), ``program_stopped`` (name,
      reason), ``program_resumed``, ``move_done`` (asynchronous), ``protective_stop`` (source:
      "injected" | "triggerProtectiveStop"), ``protective_stop_released``, ``emergency_stop``,
      ``emergency_stop_released``, ``watchdog_fired`` (frequency), ``script_error`` (message, e.g. a
      NaN servoL target: the program stops as on a real controller), ``arm_error`` (message).
    * I/O: ``digital_out`` (index 0-7 standard / 8-15 configurable / 16-17 tool, level).
    * connections: ``rtde_connect``/``rtde_disconnect``/``rtde_start`` (connection),
      ``rtde_recipe`` (connection, direction, id, names, types), ``connections_dropped`` (count,
      refuse_reconnect, dashboard), ``dashboard`` (line, reply).
    """

    def __init__(self, maxlen: int = 100_000):
        self._events: collections.deque[Event] = collections.deque(maxlen=maxlen)
        self._cond = threading.Condition()

    def add(self, kind: str, t: float | None = None, **data: Any) -> Event:
        ev = Event(time.monotonic() if t is None else t, kind, data)
        with self._cond:
            self._events.append(ev)
            self._cond.notify_all()
        return ev

    def events(self, kinds: str | Iterable[str] | None = None, since: float | None = None) -> list[Event]:
        """Events of the given kind(s) (all if None) with ``t >= since``, oldest first."""
        if isinstance(kinds, str):
            kinds = {kinds}
        elif kinds is not None:
            kinds = set(kinds)
        with self._cond:
            evs = list(self._events)
        return [e for e in evs if (kinds is None or e.kind in kinds) and (since is None or e.t >= since)]

    def first(self, kinds: str | Iterable[str], since: float | None = None) -> Event | None:
        evs = self.events(kinds, since)
        return evs[0] if evs else None

    def wait_for(self, kinds: str | Iterable[str], timeout: float, since: float | None = None) -> Event | None:
        """Block until an event of the kind(s) (with t >= since) exists; None on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            ev = self.first(kinds, since)
            if ev is not None:
                return ev
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            with self._cond:
                self._cond.wait(min(remaining, 0.05))

    def count(self, kinds: str | Iterable[str], since: float | None = None) -> int:
        return len(self.events(kinds, since))

    def clear(self) -> None:
        with self._cond:
            self._events.clear()


def poll_until(predicate: Callable[[], bool], timeout: float, poll: float) -> bool:
    """Poll ``predicate`` every ``poll`` seconds until it holds or ``timeout`` passes; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return bool(predicate())
