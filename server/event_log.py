"""The service's event log: append-only, thread-safe, bounded, with a sequence number that never resets.

Owns :class:`EventLog` (paging by ``since``, filtering by type); the engine's events are moved into it
after every step and command.
"""

from __future__ import annotations

import threading
from typing import Any

EVENT_CAPACITY = 100_000        # events kept in memory (oldest dropped first)


class EventLog:
    """Append-only, thread-safe event list with a service-wide sequence number (never reset)."""

    def __init__(self, capacity: int = EVENT_CAPACITY, last_seq: int = 0):
        """``last_seq``: the number the log continues after (the run store's largest, after a restart)."""
        self._lock = threading.Lock()
        self._events: list[dict[str, Any]] = []
        self._seq = int(last_seq)
        self._capacity = capacity

    def preload(self, events: list[dict[str, Any]]) -> None:
        """Put back events that already have their numbers (a resumed run's, from the store), oldest first."""
        with self._lock:
            kept = [dict(event) for event in events if event["seq"] <= self._seq][-self._capacity:]
            self._events = kept + [event for event in self._events if event["seq"] > self._seq]

    @property
    def last_seq(self) -> int:
        return self._seq

    def extend(self, events: list[dict[str, Any]]) -> None:
        with self._lock:
            for event in events:
                self._seq += 1
                event["seq"] = self._seq
                self._events.append(event)
            if len(self._events) > self._capacity:
                del self._events[: len(self._events) - self._capacity + self._capacity // 10]

    def page(self, since: int = 0, kind: str | None = None, limit: int = 100) -> tuple[list[dict[str, Any]], int]:
        """Events with seq > since (of one type if given), oldest first; and the next ``since``."""
        with self._lock:
            if not self._events:
                return [], self._seq
            start = max(0, since - self._events[0]["seq"] + 1)
            out: list[dict[str, Any]] = []
            for event in self._events[start:]:
                if kind is None or event["type"] == kind:
                    out.append(dict(event))
                    if len(out) >= limit:
                        return out, event["seq"]
            return out, self._seq
