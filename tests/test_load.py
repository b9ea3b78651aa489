"""Fair load (app/queue.py): torch work queued behind one lock, the queue bounded globally and per viewer with an
immediate "busy, position N" answer, the scene's own work never refused, and GETs served while the lock is held."""

from __future__ import annotations

import threading
import time

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.queue import VIEWER, Busy, ComputeQueue
from app.settings import Settings


def _hold(queue: ComputeQueue, viewer: str | None, entered: threading.Event, release: threading.Event) -> None:
    VIEWER.set(viewer)
    with queue:
        entered.set()
        release.wait(10)


def test_the_queue_is_bounded_per_viewer_and_overall_and_says_the_position() -> None:
    queue = ComputeQueue(max_waiting=2, per_viewer=1)
    entered, release = threading.Event(), threading.Event()
    holder = threading.Thread(target=_hold, args=(queue, "10.0.0.1", entered, release))
    holder.start()
    assert entered.wait(5)
    waiting_entered = threading.Event()
    waiter = threading.Thread(target=_hold, args=(queue, "10.0.0.2", waiting_entered, release))
    waiter.start()
    time.sleep(0.2)
    assert queue.snapshot()["queued"] == 2 and not waiting_entered.is_set()
    VIEWER.set("10.0.0.1")
    with pytest.raises(Busy, match="1 of your requests") as mine, queue:
        pass
    assert mine.value.position == 3
    VIEWER.set("10.0.0.3")
    with pytest.raises(Busy, match="you would be number 3"), queue:
        pass
    VIEWER.set(None)  # the scene's and the server's own work waits, never refused
    scene_done = threading.Event()

    def scene() -> None:
        with queue:
            scene_done.set()

    scene_thread = threading.Thread(target=scene)
    scene_thread.start()
    release.set()
    holder.join(5)
    waiter.join(5)
    scene_thread.join(5)
    assert scene_done.is_set() and waiting_entered.is_set()
    assert queue.snapshot()["queued"] == 0


def test_reentering_from_the_holding_thread_does_not_queue_again() -> None:
    queue = ComputeQueue(max_waiting=1, per_viewer=1)
    VIEWER.set("10.0.0.1")
    with queue, queue:
        assert queue.snapshot()["queued"] == 1
    assert queue.snapshot()["queued"] == 0


def test_a_busy_server_answers_429_with_the_position_at_once_and_keeps_serving_reads(tmp_path) -> None:
    app = create_app(Settings(data_dir=tmp_path, start_viser=False, max_queued=2, max_queued_per_viewer=1),
                     jobs=False)
    client = TestClient(app)
    service = app.state.service
    entered, release = threading.Event(), threading.Event()
    holder = threading.Thread(target=_hold, args=(service.lock, None, entered, release))  # a long scene task
    holder.start()
    assert entered.wait(5)
    body = {"agent": "coordination_ring/sp-s0", "games": 2, "steps": 20}
    answers: list = []
    first = threading.Thread(target=lambda: answers.append(client.post("/api/evaluations", json=body)))
    first.start()
    time.sleep(0.5)
    started = time.perf_counter()
    second = client.post("/api/evaluations", json=body)  # the same viewer: its first is still queued
    assert second.status_code == 429 and time.perf_counter() - started < 2.0
    assert "busy" in second.json()["detail"] and second.json()["position"] == 3
    assert second.headers["retry-after"] == "2"
    reads = []
    for _ in range(5):
        started = time.perf_counter()
        assert client.get("/api/agents").status_code == 200
        reads.append(time.perf_counter() - started)
    assert max(reads) < 2.0  # the event loop is not blocked by the queued torch work
    release.set()
    holder.join(5)
    first.join(30)
    assert answers and answers[0].status_code == 201  # the queued one ran once the lock was free
    assert service.lock.snapshot()["queued"] == 0


@pytest.mark.slow
def test_a_small_room_against_a_real_server_gets_every_answer() -> None:
    """``batlab bench load`` at small scale: a real ``batlab serve`` subprocess with its scene, 4 viewers from 4
    addresses for 8 s; every request answered, none 5xx, every scene connection held; then 15 hostile uploads, each
    refused."""
    from app.bench_load import bench_load, format_load

    report = bench_load(viewers=4, seconds=8, games=8, steps=100, eval_every_s=2, fuzz=15)
    text = format_load(report)
    hostile = report["hostile_uploads"]["by_kind"]
    assert all(c["refused"] == c["tried"] == 3 for c in hostile.values()) and len(hostile) == 5, text
    assert report["lost"] == [] and report["server_errors"] == [], text
    assert report["gets"]["count"] >= 4 * 3 * 4 and report["evaluations"]["count"] >= 4, text
    assert report["scenes_opened"] == 4 and report["scene_drops"] == [], text
    assert report["gets"]["p95_s"] < 2.0, text
