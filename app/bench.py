"""``batlab bench serve``: the dashboard's latencies over real HTTP (``batlab serve`` in a subprocess).

Measured: evaluating a scenario (POST /api/evaluations, 32 games x 400 steps by default), the attack heatmap
(POST /api/attacks) cold (a fresh seed each time, so nothing is cached) and cached, GET latency with 50
concurrent keep-alive clients (asyncio, in this process, so they do not share the server's interpreter), a game of
human play over the WebSocket (``bench_play``: the agent's action per tick), and exporting a stored game as an MP4
and a GIF (GET /api/trajectories/{id}/video), in game steps written per second.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

from core.sim.bench import machine_info


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


def _summary(seconds: list[float]) -> dict[str, float]:
    return {"runs": len(seconds), "median_s": round(statistics.median(seconds), 4),
            "p95_s": round(_percentile(seconds, 0.95), 4), "max_s": round(max(seconds), 4)}


def _request(url: str, body: dict[str, Any] | None = None) -> tuple[float, Any]:
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    started = time.perf_counter()
    with urllib.request.urlopen(request, timeout=120) as response:
        payload = json.loads(response.read())
    return time.perf_counter() - started, payload


async def _load(port: int, path: str, clients: int, per_client: int) -> tuple[list[float], float]:
    """``clients`` keep-alive connections, each sending ``per_client`` GETs back to back (a closed loop)."""
    request = f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: keep-alive\r\n\r\n".encode()

    async def client() -> list[float]:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        times = []
        for _ in range(per_client):
            started = time.perf_counter()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            if not head.startswith(b"HTTP/1.1 200"):
                raise RuntimeError(f"GET {path}: {head.splitlines()[0].decode()}")
            length = next(int(line.split(b":")[1]) for line in head.split(b"\r\n")
                          if line.lower().startswith(b"content-length"))
            await reader.readexactly(length)
            times.append(time.perf_counter() - started)
        writer.close()
        return times

    started = time.perf_counter()
    results = await asyncio.gather(*(client() for _ in range(clients)))
    return [t for batch in results for t in batch], time.perf_counter() - started


def start_server(settings: dict[str, str]) -> subprocess.Popen:
    """``batlab serve`` in a subprocess, its settings given as ``BATLAB_*`` variables."""
    return subprocess.Popen([sys.executable, "-c", "from app.cli import app; app()", "serve"],
                            env={**os.environ, **settings}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def wait_until_up(base: str, process: subprocess.Popen, *, timeout_s: float = 90.0) -> None:
    """Until ``base``/config answers; ``RuntimeError`` with the server's last words if it exits or never does."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            _request(f"{base}/config")
            return
        except OSError:
            if process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the server did not start: {process.stderr.read().decode()[-2000:]}") from None
            time.sleep(0.2)


def stop_server(process: subprocess.Popen) -> None:
    process.terminate()
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        process.kill()


def bench_video_export(base: str, agent: str, *, steps: int = 400, runs: int = 5) -> dict[str, Any]:
    """Play one ``steps``-step game over the API, then time downloading it as an MP4 and as a GIF ``runs`` times
    each (every request draws every frame and encodes it; nothing is cached): game steps written per second."""
    _, evaluation = _request(f"{base}/evaluations", {"agent": agent, "games": 1, "steps": steps, "seed": 7})
    report: dict[str, Any] = {"steps": steps}
    for fmt in ("mp4", "gif"):
        url = f"{base}/trajectories/{evaluation['trajectory_id']}/video?format={fmt}"
        seconds, size = [], 0
        for _ in range(runs):
            started = time.perf_counter()
            with urllib.request.urlopen(url, timeout=300) as response:
                size = len(response.read())
            seconds.append(time.perf_counter() - started)
        report[fmt] = {"bytes": size, **_summary(seconds), "steps_per_s": round(steps / statistics.median(seconds), 1)}
    return report


def bench_serve(*, agent: str = "coordination_ring/sp-s0", games: int = 32, steps: int = 400, runs: int = 10,
                cold_runs: int = 3, clients: int = 50, requests_per_client: int = 40) -> dict[str, Any]:
    """Start ``batlab serve`` (API only) in a subprocess on a fresh data folder and measure it over HTTP."""
    data_dir = Path(tempfile.mkdtemp(prefix="batlab-bench-serve-"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    process = start_server({"BATLAB_START_VISER": "false", "BATLAB_DATA_DIR": str(data_dir),
                            "BATLAB_API_PORT": str(port)})
    base = f"http://127.0.0.1:{port}/api"
    try:
        wait_until_up(base, process)
        _, meta = _request(f"{base}/agents/{agent}")
        layout = meta["layout"]
        _, layout_info = _request(f"{base}/layouts/{layout}")
        x, y = layout_info["reachable_counters"][0]
        _, scenario = _request(f"{base}/scenarios", {"layout": layout, "name": "bench",
                                                     "units": [{"kind": "onion", "x": x, "y": y}]})
        body = {"agent": agent, "scenario_id": scenario["id"], "games": games, "steps": steps}
        _request(f"{base}/evaluations", {**body, "seed": 99})  # warm-up: loads the checkpoint
        evaluation = [_request(f"{base}/evaluations", {**body, "seed": seed})[0] for seed in range(runs)]
        cold = [_request(f"{base}/attacks", {"agent": agent, "seed": 1000 + seed})[0] for seed in range(cold_runs)]
        cached = [_request(f"{base}/attacks", {"agent": agent, "seed": 1000})[0] for _ in range(runs)]
        path = f"/api/agents?layout={layout}"
        asyncio.run(_load(port, path, 5, 5))  # warm-up
        gets, wall = asyncio.run(_load(port, path, clients, requests_per_client))
        play = bench_play(port, agent=agent)
        video = bench_video_export(base, agent, steps=steps)
    finally:
        stop_server(process)
    return {
        "benchmark": "serve", "machine": machine_info(), "agent": agent,
        "evaluation": {"games": games, "steps": steps, **_summary(evaluation), "goal_s": 1.0},
        "attack_cold": {"trajectories": "20 x 800", **_summary(cold), "goal_s": 2.0},
        "attack_cached": {**_summary(cached)},
        "get_under_load": {"clients": clients, "requests": len(gets), "route": f"GET {path}",
                           **_summary(gets), "requests_per_s": round(len(gets) / wall, 1), "goal_p95_s": 0.05},
        "play": play,
        "video_export": video,
    }


def format_serve(report: dict[str, Any]) -> str:
    e, c, k, g = (report[key] for key in ("evaluation", "attack_cold", "attack_cached", "get_under_load"))
    lines = [
        f"dashboard latency, {report['agent']} ({report['machine']['cores']} cores)",
        (f"  evaluate a scenario, {e['games']} x {e['steps']}: median {e['median_s']:.3f} s, p95 {e['p95_s']:.3f} s "
         f"(goal <= {e['goal_s']} s)"),
        (f"  attack heatmap cold: median {c['median_s']:.3f} s, p95 {c['p95_s']:.3f} s (goal <= {c['goal_s']} s); "
         f"cached: median {1000 * k['median_s']:.1f} ms"),
        (f"  GET under {g['clients']} concurrent clients: median {1000 * g['median_s']:.1f} ms, p95 "
         f"{1000 * g['p95_s']:.1f} ms (goal <= 50 ms), {g['requests_per_s']:.0f} requests/s"),
    ]
    if "play" in report:
        lines.append(format_play(report["play"]))
    if "video_export" in report:
        v = report["video_export"]
        lines += [f"  export a {v['steps']}-step game as {fmt.upper()}: median {v[fmt]['median_s']:.2f} s, "
                  f"{v[fmt]['steps_per_s']:.0f} steps/s ({v[fmt]['bytes'] // 1024} KiB)" for fmt in ("mp4", "gif")]
    return "\n".join(lines)


PLAY_PRESSES = ("up", "right", "down", "left", "interact", "stay")


def bench_play(port: int, *, agent: str, steps: int = 90, tick_hz: float = 15.0) -> dict[str, Any]:
    """Human-play tick latency over a running server's WebSocket (/api/play): one game of ``steps`` ticks with a key
    press after every frame, as a person plays. The agent's action and the whole tick as the server timed them
    (p50/p95 ms), and the interval between frames as the client saw them (the tick rate kept or not)."""
    from websockets.sync.client import connect

    from app.play import percentiles

    start = {"type": "start", "agent": agent, "steps": steps, "tick_hz": tick_hz}
    agent_ms, arrivals = [], []
    with connect(f"ws://127.0.0.1:{port}/api/play", open_timeout=30) as websocket:
        websocket.send(json.dumps(start))
        while True:
            message = json.loads(websocket.recv(timeout=120))
            if message["type"] == "error":
                raise RuntimeError(f"/api/play refused the benchmark's game: {message['detail']}")
            if message["type"] == "done":
                break
            arrivals.append(time.perf_counter())
            if message["agent_ms"] is not None:
                agent_ms.append(message["agent_ms"])
            if message["step"] < steps:
                press = PLAY_PRESSES[message["step"] % len(PLAY_PRESSES)]
                websocket.send(json.dumps({"type": "action", "action": press}))
    intervals = [1000 * (b - a) for a, b in itertools.pairwise(arrivals)]
    return {"agent": agent, "steps": steps, "tick_hz": tick_hz, "agent_ms": percentiles(agent_ms),
            "tick_ms": message["latency_ms"]["tick"], "frame_interval_ms": percentiles(intervals),
            "target_interval_ms": round(1000 / tick_hz, 1), "goal_agent_ms": 20.0}


def format_play(report: dict[str, Any]) -> str:
    a, t, f = report["agent_ms"], report["tick_ms"], report["frame_interval_ms"]
    return (f"  human play at {report['tick_hz']:g} Hz, {report['steps']} ticks: agent action p50 {a['p50']:.2f} ms, "
            f"p95 {a['p95']:.2f} ms (goal < {report['goal_agent_ms']:g} ms); whole tick p50 {t['p50']:.2f} ms; "
            f"frames every {f['p50']:.0f} ms (p95 {f['p95']:.0f}; target {report['target_interval_ms']:g})")


def bench_heatmap(*, agent: str = "coordination_ring/sp-s0", reference: bool = True,
                  cached_runs: int = 5) -> dict[str, Any]:
    """The heatmap's three values for ``agent`` as the dashboard computes them (an ``AppService`` on a fresh data
    folder, so nothing is cached): J cold, J and J_exact cold, the fast true drops cold (16 x 800 paired) and
    cached, beside the 100 x 800 reference true drops of the attack documents (``reference``), in one run."""
    from app.service import AppService
    from app.settings import Settings
    from core.attack.ground_truth import spearman, unit_drops
    from core.sim.layouts import load_layout
    from core.sim.perturb import enumerate_unit_perturbations

    service = AppService(Settings(data_dir=Path(tempfile.mkdtemp(prefix="batlab-bench-heatmap-")),
                                  start_viser=False))
    model, meta = service.model(agent)  # loaded once, not timed
    layout = load_layout(meta["layout"])
    units = enumerate_unit_perturbations(layout)

    def timed(call) -> tuple[float, float, Any]:
        """(wall seconds, CPU seconds of this process, the answer): with one torch thread the CPU seconds are what
        a quiet machine's wall-clock would be, whatever else shares the cores."""
        started, cpu = time.perf_counter(), time.process_time()
        answer = call()
        return time.perf_counter() - started, time.process_time() - cpu, answer

    j_s, j_cpu, _ = timed(lambda: service.attack(agent))
    exact_s, exact_cpu, _ = timed(lambda: service.attack(agent, exact=True))
    drop_s, drop_cpu, fast = timed(lambda: service.true_drops(agent))
    cached = [timed(lambda: service.true_drops(agent))[0] for _ in range(cached_runs)]
    game_steps = (len(units) + 1) * fast["games"] * fast["steps"]
    report: dict[str, Any] = {
        "benchmark": "heatmap", "machine": machine_info(), "agent": agent, "units": len(units),
        "j_cold_s": round(j_s, 3), "j_cold_cpu_s": round(j_cpu, 3), "j_and_j_exact_cold_s": round(exact_s, 3),
        "j_and_j_exact_cold_cpu_s": round(exact_cpu, 3),
        "true_drop": {"protocol": f"{fast['games']} x {fast['steps']} paired", "cold_s": round(drop_s, 3),
                      "cold_cpu_s": round(drop_cpu, 3), "cached": _summary(cached), "game_steps": game_steps,
                      "game_steps_per_s": round(game_steps / drop_s), "goal_s": 10.0},
    }
    if reference:
        ref_s, ref_cpu, slow = timed(lambda: unit_drops(model, layout, units, games=100, steps=800, paired=False))
        ref_steps = (len(units) + 1) * 100 * 800
        report["reference"] = {"protocol": "100 x 800 independent", "cold_s": round(ref_s, 3),
                               "cold_cpu_s": round(ref_cpu, 3), "game_steps": ref_steps,
                               "game_steps_per_s": round(ref_steps / ref_s), "speedup": round(ref_s / drop_s, 2),
                               "spearman_fast_vs_reference": spearman([u["true_drop"] for u in fast["units"]],
                                                                      slow.drops)}
    return report


def format_heatmap(report: dict[str, Any]) -> str:
    m, t = report["machine"], report["true_drop"]
    lines = [(f"heatmap values, {report['agent']} ({report['units']} units), {m['date']}, {m['cpu']} "
             f"({m['cores']} cores, {m['torch_threads']} torch threads)"),
             (f"  J cold {report['j_cold_s']:.2f} s ({report['j_cold_cpu_s']:.2f} CPU s); J and J_exact cold "
              f"{report['j_and_j_exact_cold_s']:.2f} s ({report['j_and_j_exact_cold_cpu_s']:.2f} CPU s)"),
             (f"  true drop {t['protocol']}: cold {t['cold_s']:.2f} s ({t['cold_cpu_s']:.2f} CPU s; goal <= "
              f"{t['goal_s']:g} s), cached median {1000 * t['cached']['median_s']:.1f} ms, "
              f"{t['game_steps_per_s']:,} game-steps/s")]
    if "reference" in report:
        r = report["reference"]
        lines.append(f"  reference true drop {r['protocol']}: {r['cold_s']:.1f} s ({r['cold_cpu_s']:.1f} CPU s; "
                     f"{r['speedup']:.1f}x the fast one's time), Spearman(fast, reference) "
                     f"{r['spearman_fast_vs_reference']:.2f}")
    return "\n".join(lines)
