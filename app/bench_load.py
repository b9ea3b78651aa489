"""``batlab bench load``: a room of viewers against ``batlab serve`` on loopback, for a fixed time.

Every simulated viewer comes from its own loopback address (127.0.0.10, .11, ...: Linux routes all of 127/8 to
loopback), so the server's per-viewer queue limit (app.queue) sees them as different people. Each one polls the
landing page's reads (config, agents, jobs) about once a second, keeps a viser scene connection open (it receives
the scene's messages) and asks for an evaluation (32 games x 400 steps by default) every ``eval_every_s``. Every
loop is bounded in count and in time and stops by itself. The report: GET and evaluation latencies (median, p95),
the evaluations' queue wait (latency less the seconds the server says the games took), the "busy" answers (429,
with their positions), 5xx answers and lost requests (no answer: a timeout or a dropped connection), and the scene
connections that dropped; then hostile uploads to the same server, counted as refused, accepted, 5xx or lost. A
benchmark measures and prints; nothing is asserted here.
"""

from __future__ import annotations

import asyncio
import socket
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from app.bench import _percentile, start_server, stop_server, wait_until_up
from core.sim.bench import machine_info


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(seconds: list[float]) -> dict[str, Any]:
    if not seconds:
        return {"count": 0}
    return {"count": len(seconds), "median_s": round(statistics.median(seconds), 4),
            "p95_s": round(_percentile(seconds, 0.95), 4), "max_s": round(max(seconds), 4)}


async def _viewer(index: int, base: str, viser_port: int | None, agent: str, body: dict[str, Any],
                  deadline: float, eval_every_s: float, tally: dict[str, Any]) -> None:
    import httpx
    import websockets

    address = f"127.0.0.{10 + index}"
    transport = httpx.AsyncHTTPTransport(local_address=address)
    stop = asyncio.Event()

    async def scene() -> None:
        if viser_port is None:
            return
        try:
            import viser

            async with websockets.connect(f"ws://127.0.0.1:{viser_port}/", local_addr=(address, 0),
                                          subprotocols=[f"viser-v{viser.__version__}"],  # as viser's own client
                                          max_size=64 * 2**20, open_timeout=30) as socket_:
                tally["scenes_opened"] += 1
                while not stop.is_set():
                    try:
                        await asyncio.wait_for(socket_.recv(), timeout=1.0)
                        tally["scene_messages"] += 1
                    except TimeoutError:
                        continue
        except Exception as error:  # noqa: BLE001 (a benchmark counts what went wrong, it does not stop)
            tally["scene_drops"].append(f"viewer {index}: {type(error).__name__}: {error}"[:200])

    async def request(client, kind: str, method: str, path: str, json_body=None) -> None:
        started = time.perf_counter()
        try:
            response = await client.request(method, base + path, json=json_body, timeout=180)
        except Exception as error:  # noqa: BLE001
            tally["lost"].append(f"{method} {path}: {type(error).__name__}")
            return
        elapsed = time.perf_counter() - started
        tally["answers"] += 1
        if response.status_code >= 500:
            tally["server_errors"].append(f"{method} {path}: {response.status_code}")
        elif response.status_code == 429:
            tally["busy_positions"].append(response.json().get("position"))
        elif response.status_code < 300:
            tally[kind].append(elapsed)
            if kind == "evaluations":
                served = response.json().get("seconds") or 0.0
                tally["queue_waits"].append(max(0.0, elapsed - served))
        else:
            tally["client_errors"].append(f"{method} {path}: {response.status_code}")

    scene_task = asyncio.create_task(scene())
    next_eval = time.monotonic() + (index % 10) * eval_every_s / 10  # spread the viewers' evaluations
    async with httpx.AsyncClient(transport=transport) as client:
        for _ in range(10_000):  # bounded in count as well as in time
            if time.monotonic() >= deadline:
                break
            for path in ("/config", f"/agents?layout={body['layout']}", "/jobs"):
                await request(client, "gets", "GET", path)
            if time.monotonic() >= next_eval:
                next_eval += eval_every_s
                await request(client, "evaluations", "POST", "/evaluations",
                              {"agent": agent, "games": body["games"], "steps": body["steps"], "seed": index})
            await asyncio.sleep(1.0)
    stop.set()
    await scene_task


def bench_load(*, viewers: int = 20, seconds: float = 120.0, agent: str = "coordination_ring/sp-s0",
               games: int = 32, steps: int = 400, eval_every_s: float = 10.0, scene: bool = True,
               fuzz: int = 200) -> dict[str, Any]:
    """Start ``batlab serve`` on a fresh data folder, run ``viewers`` simulated viewers for ``seconds``, then send
    it ``fuzz`` hostile uploads (``hostile_inputs``)."""
    data_dir = Path(tempfile.mkdtemp(prefix="batlab-bench-load-"))
    port, viser_port = _free_port(), _free_port()
    process = start_server({"BATLAB_START_VISER": "true" if scene else "false", "BATLAB_DATA_DIR": str(data_dir),
                            "BATLAB_API_PORT": str(port), "BATLAB_VISER_PORT": str(viser_port),
                            "BATLAB_MAX_WORKSPACES": str(max(32, viewers + 4))})
    base = f"http://127.0.0.1:{port}/api"
    tally: dict[str, Any] = {"gets": [], "evaluations": [], "queue_waits": [], "busy_positions": [], "lost": [],
                             "server_errors": [], "client_errors": [], "answers": 0, "scenes_opened": 0,
                             "scene_messages": 0, "scene_drops": []}
    try:
        wait_until_up(base, process)
        layout = agent.split("/")[0]
        started = time.monotonic()

        async def room() -> None:
            deadline = time.monotonic() + seconds
            body = {"layout": layout, "games": games, "steps": steps}
            await asyncio.gather(*(_viewer(i, base, viser_port if scene else None, agent, body, deadline,
                                           eval_every_s, tally) for i in range(viewers)))

        asyncio.run(room())
        wall = time.monotonic() - started
        memory = {"after_room_mib": _peak_mib(process.pid)}
        hostile = asyncio.run(_fuzz(base, fuzz)) if fuzz else None
        memory["after_hostile_uploads_mib"] = _peak_mib(process.pid)
    finally:
        stop_server(process)
    return {
        "benchmark": "load", "machine": machine_info(), "agent": agent, "viewers": viewers, "seconds": round(wall, 1),
        "evaluation_size": f"{games} x {steps}", "eval_every_s": eval_every_s, "scene": scene,
        "gets": _stats(tally["gets"]), "evaluations": _stats(tally["evaluations"]),
        "queue_wait": _stats(tally["queue_waits"]),
        "busy": {"count": len(tally["busy_positions"]), "positions": sorted(set(tally["busy_positions"]))},
        "answers": tally["answers"], "server_errors": tally["server_errors"], "client_errors": tally["client_errors"],
        "lost": tally["lost"], "scenes_opened": tally["scenes_opened"], "scene_messages": tally["scene_messages"],
        "scene_drops": tally["scene_drops"], "hostile_uploads": hostile, "server_peak_memory": memory,
    }


def _peak_mib(pid: int) -> float | None:
    """The server process's peak resident memory so far (VmHWM), MiB; None where /proc has no such file."""
    try:
        line = next(x for x in Path(f"/proc/{pid}/status").read_text().splitlines() if x.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return None
    return round(int(line.split()[1]) / 1024, 1)


def hostile_inputs(count: int, *, seed: int = 0) -> list[tuple[str, str, dict[str, Any]]]:
    """``count`` hostile uploads for the five upload routes, (kind, route, httpx request arguments): random and
    truncated agent files, a safetensors header claiming more than the file, ``.layout`` texts nested deep or of
    random characters, scenario and trajectory imports of random or deeply nested JSON. Seeded: every run sends the
    same ones. (The CI fuzz, tests/test_upload_fuzz.py, draws its own with hypothesis.)"""
    import random
    import struct

    rng = random.Random(seed)

    def noise(size: int) -> bytes:
        return bytes(rng.randrange(256) for _ in range(size))

    def agent(name: str, data: bytes) -> dict[str, Any]:
        return {"data": {"layout": "cramped_room", "name": "hostile"}, "files": {"file": (name, data)}}

    makers = [
        ("onnx", "/agents/import", lambda: agent("x.onnx", noise(rng.randrange(0, 4096)))),
        ("safetensors", "/agents/import", lambda: agent("x.safetensors", struct.pack("<Q", rng.randrange(2**40))
                                                        + noise(rng.randrange(0, 256)))),
        ("layout", "/layouts/import", lambda: {"json": {"name": "hostile", "text": rng.choice(
            ["{" * rng.randrange(1, 20_000), "[" * 5000 + "]" * 5000, noise(200).decode("latin-1"),
             "__import__('os').system('true')"])}}),
        ("scenario", "/scenarios/import", lambda: {"json": rng.choice(
            [{"layout": "../etc", "units": []}, {"layout": "cramped_room", "units": [{"kind": "onion"}] * 50},
             [[[[[]]]]], {"units": "x" * 1000}, None])}),
        ("trajectory", "/trajectories/import", lambda: {"content": rng.choice(
            [b"[" * 100_000 + b"]" * 100_000, noise(rng.randrange(1, 2000)), b'{"ep_states": [[{}]]}']),
            "headers": {"Content-Type": "application/json"}}),
    ]
    return [(kind, route, make()) for kind, route, make in (makers[i % len(makers)] for i in range(count))]


async def _fuzz(base: str, count: int) -> dict[str, Any]:
    """Send ``hostile_inputs(count)`` one after another; count how each was answered and the slowest answer."""
    import httpx

    tally: dict[str, dict[str, int]] = {}
    slowest = 0.0
    async with httpx.AsyncClient(timeout=60) as client:
        for kind, route, request in hostile_inputs(count):
            counts = tally.setdefault(kind, {"tried": 0, "refused": 0, "accepted": 0, "server_errors": 0,
                                             "lost": 0})
            counts["tried"] += 1
            started = time.perf_counter()
            try:
                response = await client.post(base + route, **request)
            except Exception:  # noqa: BLE001 (counted, not raised: a benchmark)
                counts["lost"] += 1
                continue
            slowest = max(slowest, time.perf_counter() - started)
            if response.status_code >= 500:
                counts["server_errors"] += 1
            elif 400 <= response.status_code < 500 and response.json().get("detail"):
                counts["refused"] += 1
            else:
                counts["accepted"] += 1
    return {"by_kind": tally, "slowest_s": round(slowest, 3)}


def format_load(report: dict[str, Any]) -> str:
    machine, g, e, w = report["machine"], report["gets"], report["evaluations"], report["queue_wait"]
    lines = [f"batlab load benchmark, {machine['date']}, {machine['cpu']} ({machine['cores']} cores): "
             f"{report['viewers']} viewers for {report['seconds']} s against batlab serve on loopback"
             + (" (with the viser scene)" if report["scene"] else "")]
    if g["count"]:
        lines.append(f"  GET (config, agents, jobs): {g['count']} answered, median {g['median_s']} s, "
                     f"p95 {g['p95_s']} s, max {g['max_s']} s")
    if e["count"]:
        lines.append(f"  evaluations ({report['evaluation_size']}): {e['count']} done, median {e['median_s']} s, "
                     f"p95 {e['p95_s']} s; queue wait median {w['median_s']} s, p95 {w['p95_s']} s")
    lines.append(f"  busy answers (429): {report['busy']['count']} (positions {report['busy']['positions']}); "
                 f"5xx: {len(report['server_errors'])}; lost requests: {len(report['lost'])}; other 4xx: "
                 f"{len(report['client_errors'])}")
    if report["scene"]:
        lines.append(f"  scene: {report['scenes_opened']} of {report['viewers']} connections opened, "
                     f"{report['scene_messages']} messages received, {len(report['scene_drops'])} dropped")
    if report.get("hostile_uploads"):
        hostile = report["hostile_uploads"]
        kinds = hostile["by_kind"].items()
        lines.append("  hostile uploads afterwards: " + ", ".join(
            f"{kind} {c['refused']}/{c['tried']} refused" for kind, c in kinds)
            + f"; accepted {sum(c['accepted'] for _, c in kinds)}, 5xx {sum(c['server_errors'] for _, c in kinds)}, "
            f"lost {sum(c['lost'] for _, c in kinds)}; slowest answer {hostile['slowest_s']} s")
    memory = report.get("server_peak_memory") or {}
    if memory.get("after_room_mib") is not None:
        lines.append(f"  server peak memory: {memory['after_room_mib']} MiB after the room, "
                     f"{memory['after_hostile_uploads_mib']} MiB after the hostile uploads")
    for key in ("server_errors", "lost", "client_errors", "scene_drops"):
        for entry in report[key][:5]:
            lines.append(f"    {key}: {entry}")
    return "\n".join(lines)
