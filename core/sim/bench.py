"""Simulator benchmark: batlab's env-steps/s with both chefs' observations, and the reference packages' beside it.

A benchmark measures and prints; nothing here is asserted. Each figure is the number of environment steps (one joint
action in one game, with both chefs' 26-channel observations encoded) per second of wall-clock. The references:
overcooked_ai (``overcooked==0.2.1``, one game, when installed) and JaxMARL's XLA-compiled CPU step
(``core/sim/jaxmarl_bench.py``, run in a subprocess by an interpreter that has ``jaxmarl``: this one when it has
it, else ``--reference-python`` / ``BATLAB_REFERENCE_PYTHON``; ``pip install -e .[reference]`` or a separate venv).
"""

from __future__ import annotations

import datetime
import importlib.util
import json
import os
import platform
import random
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from core.sim.dynamics import step
from core.sim.encoding import encode
from core.sim.layouts import load_layout
from core.sim.state import initial_state

DEFAULT_BATCHES = (1, 64, 256, 1024, 4096)
DEFAULT_LAYOUTS = ("coordination_ring", "matrix")
REFERENCE_HORIZON = 400


@dataclass
class Measurement:
    implementation: str
    layout: str
    batch: int
    obs_dtype: str
    obs_buffer: str
    steps: int
    seconds: float

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.seconds


def measure_batlab(
    layout_name: str,
    batch: int,
    *,
    seconds: float,
    obs_dtype: torch.dtype = torch.uint8,
    preallocated: bool = True,
    device: str = "cpu",
    seed: int = 0,
) -> Measurement:
    """Random joint actions drawn every step; ``preallocated`` writes observations into one reused buffer
    (the rollout-storage pattern), otherwise every step allocates a fresh observation tensor."""
    layout = load_layout(layout_name)
    generator = torch.Generator(device=device).manual_seed(seed)
    state = initial_state(layout, batch, device=device)
    buffer = torch.empty(batch, 2, 26, layout.height, layout.width, dtype=obs_dtype, device=device)

    def one_step(state):
        actions = torch.randint(0, 6, (batch, 2), generator=generator, device=device)
        state, _, _ = step(layout, state, actions, validate=False)  # valid by construction, as in the rollouts
        if int(state.timestep[0]) >= REFERENCE_HORIZON:
            state = initial_state(layout, batch, device=device)
        encode(layout, state, horizon=REFERENCE_HORIZON, out=buffer if preallocated else None, dtype=obs_dtype)
        return state

    for _ in range(5):  # warm-up: lookup tables, allocator
        state = one_step(state)
    if device != "cpu":
        torch.cuda.synchronize()
    steps = 0
    start = time.perf_counter()
    while True:
        state = one_step(state)
        steps += 1
        if steps % 8 == 0:
            if device != "cpu":
                torch.cuda.synchronize()
            if time.perf_counter() - start >= seconds:
                break
    elapsed = time.perf_counter() - start
    return Measurement(
        "batlab", layout_name, batch, str(obs_dtype).removeprefix("torch."),
        "preallocated" if preallocated else "fresh", steps * batch, elapsed,
    )


def measure_reference(layout_name: str, *, seconds: float, seed: int = 0) -> Measurement | None:
    """overcooked_ai (``overcooked==0.2.1``): one game, transition plus both chefs' lossless encodings per step."""
    try:
        from overcooked.mdp.actions import Action
        from overcooked.mdp.overcooked_mdp import OvercookedGridworld
    except ImportError:
        return None
    layout = load_layout(layout_name)
    mdp = OvercookedGridworld.from_grid(
        list(layout.rows),
        {"start_all_orders": [{"ingredients": ["onion"] * 3}], "old_dynamics": True, "layout_name": layout.name},
    )
    rng = random.Random(seed)
    state = mdp.get_standard_start_state()
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        joint = [Action.INDEX_TO_ACTION[rng.randrange(6)] for _ in range(2)]
        state, _ = mdp.get_state_transition(state, joint)
        mdp.lossless_state_encoding(state, REFERENCE_HORIZON)
        steps += 1
        if state.timestep >= REFERENCE_HORIZON:
            state = mdp.get_standard_start_state()
    return Measurement("overcooked_ai", layout_name, 1, "int64", "fresh", steps, time.perf_counter() - start)


JAXMARL_SCRIPT = Path(__file__).with_name("jaxmarl_bench.py")


def reference_python(explicit: str | None = None) -> str | None:
    """The interpreter that measures JaxMARL: ``explicit``, else ``BATLAB_REFERENCE_PYTHON``, else this one if it
    has ``jaxmarl``; None when there is none."""
    chosen = explicit or os.environ.get("BATLAB_REFERENCE_PYTHON")
    if chosen:
        return chosen
    return sys.executable if importlib.util.find_spec("jaxmarl") is not None else None


def measure_jaxmarl(layout_name: str, batches: tuple[int, ...], *, seconds: float,
                    python: str) -> tuple[list[Measurement], str | None]:
    """JaxMARL's ``step_env`` and ``step`` at each batch (``core/sim/jaxmarl_bench.py`` run by ``python``), and why
    there are none where there are none."""
    command = [python, str(JAXMARL_SCRIPT), layout_name, str(seconds), *map(str, batches)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=600, check=False)
    except (OSError, subprocess.TimeoutExpired) as error:
        return [], f"reference not measured: {error}"
    rows = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 and not rows:
        return [], f"reference not measured: {done.stderr.strip().splitlines()[-1:] or done.returncode}"
    return [Measurement(r["implementation"], layout_name, r["batch"], "uint8", "scan carry", r["steps"],
                        r["seconds"]) for r in rows], None


def machine_info() -> dict[str, Any]:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
    }


def run_benchmark(
    *,
    layouts: tuple[str, ...] = DEFAULT_LAYOUTS,
    batches: tuple[int, ...] = DEFAULT_BATCHES,
    seconds: float = 2.0,
    reference: bool = True,
    extra_variants: bool = True,
    device: str = "cpu",
    reference_interpreter: str | None = None,
) -> dict[str, Any]:
    """Measure everything and return a JSON-serialisable report (figures plus ratios to the references)."""
    from core.sim.jaxmarl_bench import LAYOUTS as JAXMARL_LAYOUTS

    rows: list[Measurement] = []
    summary: list[dict[str, Any]] = []
    python = reference_python(reference_interpreter) if reference else None
    jaxmarl_note = None if python else "reference not installed (JaxMARL: pip install -e .[reference], or pass " \
        "--reference-python)"
    for name in layouts:
        ref = measure_reference(name, seconds=seconds) if reference else None
        if ref is not None:
            rows.append(ref)
        jaxmarl: dict[int, Measurement] = {}
        if python and name in JAXMARL_LAYOUTS:
            found, jaxmarl_note = measure_jaxmarl(name, tuple(b for b in batches if b > 1), seconds=seconds,
                                                  python=python)
            rows.extend(found)
            for m in found:  # the faster JaxMARL step of each batch is the one to beat
                if m.batch not in jaxmarl or m.steps_per_s > jaxmarl[m.batch].steps_per_s:
                    jaxmarl[m.batch] = m
        for batch in batches:
            ours = measure_batlab(name, batch, seconds=seconds, device=device)
            rows.append(ours)
            entry = {"layout": name, "batch": batch, "batlab_steps_per_s": round(ours.steps_per_s)}
            if ref is not None:
                entry["reference_steps_per_s"] = round(ref.steps_per_s)
                entry["ratio"] = round(ours.steps_per_s / ref.steps_per_s, 1)
            if batch in jaxmarl:
                entry["jaxmarl_steps_per_s"] = round(jaxmarl[batch].steps_per_s)
                entry["jaxmarl_step"] = jaxmarl[batch].implementation
                entry["ratio_to_jaxmarl"] = round(ours.steps_per_s / jaxmarl[batch].steps_per_s, 2)
            summary.append(entry)
        if extra_variants:
            big = max(batches)
            rows.append(measure_batlab(name, big, seconds=seconds, obs_dtype=torch.float32, device=device))
            rows.append(measure_batlab(name, big, seconds=seconds, preallocated=False, device=device))
    return {
        "machine": machine_info(),
        "device": device,
        "jaxmarl": jaxmarl_note or "measured",
        "summary": summary,
        "measurements": [dict(asdict(m), steps_per_s=round(m.steps_per_s)) for m in rows],
    }


def format_report(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        (f"batlab simulator benchmark, {m['date']}, {m['cpu']} ({m['cores']} cores, torch {m['torch']}, "
         f"{m['torch_threads']} threads), device {report['device']}"),
        "random joint actions, both chefs' 26-channel observations encoded every step",
        "",
        f"{'implementation':<14} {'layout':<20} {'batch':>6} {'obs':>8} {'buffer':>13} {'env-steps/s':>14}",
    ]
    for row in report["measurements"]:
        lines.append(
            f"{row['implementation']:<14} {row['layout']:<20} {row['batch']:>6} {row['obs_dtype']:>8} "
            f"{row['obs_buffer']:>13} {row['steps_per_s']:>14,}"
        )
    if any("ratio_to_jaxmarl" in s for s in report["summary"]):
        lines += ["", "ratio batlab / JaxMARL (its faster step at that batch, XLA-compiled on the same CPU):"]
        lines += [f"  {s['layout']:<20} batch {s['batch']:>5}: {s['ratio_to_jaxmarl']:>8.2f}x "
                  f"({s['batlab_steps_per_s']:,} vs {s['jaxmarl_steps_per_s']:,})"
                  for s in report["summary"] if "ratio_to_jaxmarl" in s]
    elif report.get("jaxmarl", "measured") != "measured":
        lines += ["", f"JaxMARL: {report['jaxmarl']}"]
    if any("ratio" in s for s in report["summary"]):
        lines += ["", "ratio batlab (uint8, preallocated) / overcooked_ai reference:"]
        for s in report["summary"]:
            if "ratio" in s:
                lines.append(f"  {s['layout']:<20} batch {s['batch']:>5}: {s['ratio']:>8.1f}x")
    return "\n".join(lines)
