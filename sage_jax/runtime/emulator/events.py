"""Event log: what the emulated controller received and did, with time.monotonic() stamps."""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from typing import Any, Iterable


@dataclasses.dataclass(frozen=True)
class Event:
    """One entry. ``t`` is ``time.monotonic()`` (same clock as the test process)."""

    t: float
    kind: str
    data: dict[str, Any]


class EventLog:
    """Thread-safe, bounded log. Kinds used by the emulator:

    commands received on RTDE (logged when the data package arrives): ``servoL`` (pose, time,
    lookahead, gain), ``servoJ`` (q), ``speedL``/``speedJ`` (xd), ``servoStop``/``speedStop``/
    ``stopL``/``stopJ`` (a), ``moveL``/``moveJ`` (pose or q, speed, acceleration, asynchronous),
    ``stopScript``, ``setWatchdog`` (frequency), ``isPoseWithinSafetyLimits`` (pose),
    ``isJointsWithinSafetyLimits`` (q), ``triggerProtectiveStop``, ``cmd`` (id, other commands);
    controller state: ``program_started`` (name), ``program_stopped`` (reason), ``script_uploaded``
    (name, bytes, marker), ``script_command`` (text), ``protective_stop`` (source),
    ``emergency_stop``, ``emergency_stop_released``, ``watchdog_fired``, ``script_error`` (message),
    ``move_done``; I/O: ``digital_out`` (index, level); connections: ``rtde_connect``,
    ``rtde_disconnect``, ``connections_dropped``, ``dashboard`` (line, reply).
    """

    def __init__(self, maxlen: int = 500_000):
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
