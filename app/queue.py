"""Fair load: the service's torch work runs one at a time behind ``ComputeQueue``, and the queue in front of it is
bounded, globally and per viewer, so that a room of viewers gets "busy" answers with their position at once instead
of waiting into a timeout.

A web request is a viewer's (``VIEWER``, set by ``app.access.AccessMiddleware`` to the client's address); the scene's
and the job dispatcher's work has no viewer: it waits in the same queue but is never refused (each workspace runs
one task at a time, and ``max_workspaces`` bounds them). Re-entering from the thread that holds the queue (a
service call inside another) does not queue again. ``snapshot()`` says how many wait or run now.
"""

from __future__ import annotations

import threading
from contextvars import ContextVar
from typing import Self

VIEWER: ContextVar[str | None] = ContextVar("batlab_viewer", default=None)
"""Who is asking (a web client's address); None for the scene's and the server's own work."""


class Busy(Exception):
    """The queue is full for this viewer or for everyone: answered 429 with the position it would have had."""

    def __init__(self, message: str, *, position: int, retry_after_s: int = 2):
        super().__init__(message)
        self.position, self.retry_after_s = position, retry_after_s


class ComputeQueue:
    """A reentrant lock with a bounded, counted queue in front of it (module docstring)."""

    def __init__(self, *, max_waiting: int, per_viewer: int):
        self.max_waiting, self.per_viewer = max_waiting, per_viewer
        self._lock = threading.RLock()
        self._state = threading.Lock()
        self._queued: list[tuple[str | None, object]] = []  # waiting and running, in arrival order
        self._held = threading.local()

    def __enter__(self) -> Self:
        depth = getattr(self._held, "depth", 0)
        if depth:  # this thread already holds it
            self._lock.acquire()
            self._held.depth = depth + 1
            return self
        viewer = VIEWER.get()
        ticket = object()
        with self._state:
            ahead = len(self._queued)
            if viewer is not None:
                mine = sum(1 for who, _ in self._queued if who == viewer)
                if mine >= self.per_viewer:
                    raise Busy(f"busy: {mine} of your requests are already queued or running (at most "
                               f"{self.per_viewer} per viewer); wait for them", position=ahead + 1)
                if ahead >= self.max_waiting:
                    raise Busy(f"busy: {ahead} requests are queued or running (at most {self.max_waiting}); "
                               f"you would be number {ahead + 1}: try again in a few seconds", position=ahead + 1)
            self._queued.append((viewer, ticket))
        try:
            self._lock.acquire()
        except BaseException:
            self._leave(ticket)
            raise
        self._held.depth, self._held.ticket = 1, ticket
        return self

    def __exit__(self, *_exc) -> None:
        self._held.depth -= 1
        if self._held.depth == 0:
            self._leave(self._held.ticket)
        self._lock.release()

    def release(self) -> None:
        """Let the lock go for a moment, still counted in the queue (a long task yielding between its steps)."""
        self._lock.release()

    def acquire(self) -> bool:
        """Take the lock back after ``release`` (or take it unqueued, as a test does)."""
        return self._lock.acquire()

    def _leave(self, ticket: object) -> None:
        with self._state:
            self._queued = [entry for entry in self._queued if entry[1] is not ticket]

    def snapshot(self) -> dict[str, int]:
        """How many wait or run now, and how many of them are viewers' requests."""
        with self._state:
            return {"queued": len(self._queued), "viewers": sum(1 for who, _ in self._queued if who is not None),
                    "max_waiting": self.max_waiting, "per_viewer": self.per_viewer}
