"""The scene's two background threads: replay playback at the chosen speed, and watching the workspace's BAT job
(its progress and curves shown as they change)."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

from app.scene.style import SPEEDS

if TYPE_CHECKING:
    from app.scene.controller import KitchenScene

JOB_POLL_S = 1.0


def play(scene: KitchenScene, stop: threading.Event) -> None:
    """Advance the replay one frame per tick while it plays; the tick follows the Speed dropdown."""
    while not stop.wait(1.0 / SPEEDS.get(scene.state.speed, 5.0)):
        scene.advance_replay()


def watch_job(scene: KitchenScene, stop: threading.Event) -> None:
    """Show the BAT job whenever its status, progress or number of metrics changes."""
    last = None
    while not stop.wait(JOB_POLL_S):
        job = scene.current_job()
        if job is None:
            continue
        key = (job["id"], job["status"], job["progress"], len(job["metrics"]))
        if key != last:
            last = key
            scene.show_job(job)


def start(scene: KitchenScene) -> threading.Event:
    """Start both threads (daemons); setting the returned event stops them."""
    stop = threading.Event()
    for target, name in ((play, "batlab-replay"), (watch_job, "batlab-job-watch")):
        threading.Thread(target=target, args=(scene, stop), name=name, daemon=True).start()
    return stop
