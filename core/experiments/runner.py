"""Run a grid: expand the spec, skip tasks whose result is stored under the same key, run the rest on a backend in
dependency order (as many at once as the backend has workers), retry a failed task up to ``max_attempts`` times,
then report it and block only what depends on it.

Keys are content addresses computed when a task's dependencies are done: its kind and parameters, and for each
dependency the weights digest of the agent it produced (train, defend) or its own key. A rerun therefore skips
exactly what nothing changed for. Some tasks are settled without running anything (``settled``): an agent that
already exists (``reuse``) is read from its sidecar, an attack whose document exists for the same weights and
settings is read from it, a measurement from the spec's measurements file or the agent's attack document; replacing
a checkpoint changes everything downstream.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, wait
from pathlib import Path
from typing import Any

from core.agents.registry import read_sidecar
from core.experiments import committed
from core.experiments.spec import ExperimentSpec
from core.experiments.store import ResultStore
from core.experiments.tasks import Task, expand, task_key

Progress = Callable[[dict[str, Any]], None]


def existing_agent(task: Task, agents_root: Path) -> dict[str, Any] | None:
    """The result of a train or defend task whose agent already exists and may be reused, else None. It carries the
    agent's own training budget (its sidecar's ``steps``), which need not be the spec's: the report shows it."""
    if task.kind not in ("train", "defend") or not task.params.get("reuse"):
        return None
    meta = read_sidecar(task.params["agent"], root=agents_root)
    if meta is None:
        return None
    return {"agent": task.params["agent"], "reused": True, "evaluation": meta.get("evaluation"),
            "weights_sha256": meta.get("weights_sha256"), "steps": meta.get("steps"), "seconds": 0.0}


def measurements_path(spec: ExperimentSpec) -> Path | None:
    return None if spec.measure.measurements is None else committed.REPO / spec.measure.measurements


def settled(task: Task, spec: ExperimentSpec, context: dict[str, str]) -> dict[str, Any] | None:
    """A task's result read from what exists instead of computed (see the module docstring), else None. Attack
    documents are looked for in ``context["documents_dir"]`` (default: ``<out_dir>/attacks``, where attacks write)."""
    agents_root = Path(context["agents_root"])
    if task.kind in ("train", "defend"):
        return existing_agent(task, agents_root)
    if task.kind not in ("attack", "measure"):
        return None
    meta = read_sidecar(task.params["agent"], root=agents_root) or {}
    sha = meta.get("weights_sha256")
    documents = Path(context.get("documents_dir") or Path(context["out_dir"]) / "attacks")
    if task.kind == "attack":
        return committed.attack_from_document(task.params, sha, documents)
    agent, config = task.params["agent"], task.params["config"]
    path = measurements_path(spec)
    cells = committed.read_measurements(path).get(committed.measurement_key(agent, sha, config)) if path else None
    cells = cells or committed.cells_from_document(agent, sha, config, documents)
    return None if cells is None else {"agent": agent, "cells": cells, "reused": True, "seconds": 0.0,
                                       "weights_sha256": sha}


def export_measurements(spec: ExperimentSpec, results: dict[str, dict[str, Any]], agents_root: Path) -> list[str]:
    """Every done measure task's cells into the spec's measurements file (none: nothing written); the keys added."""
    path = measurements_path(spec)
    if path is None:
        return []
    measured = {}
    for task_id, entry in results.items():
        result = entry.get("result") or {}
        if task_id.startswith("measure:") and entry["status"] == "done":
            sha = (result.get("weights_sha256")
                   or (read_sidecar(result["agent"], root=agents_root) or {}).get("weights_sha256"))
            measured[committed.measurement_key(result["agent"], sha, entry["params"]["config"])] = result["cells"]
    return committed.export_measurements(path, measured)


def _progress_event(state: dict[str, dict[str, Any]], total: int, running: list[str], durations: list[float],
                    workers: int, elapsed_s: float) -> dict[str, Any]:
    """Counts by status, what runs, and an ETA from the mean duration of the tasks run so far."""
    counts = {s: sum(1 for v in state.values() if v["status"] == s) for s in ("done", "failed", "blocked")}
    remaining = total - sum(counts.values()) - len(running)
    eta = None
    if durations:
        eta = (remaining + len(running)) * (sum(durations) / len(durations)) / max(workers, 1)
    return {**counts, "running": len(running), "pending": remaining, "total": total, "elapsed_s": round(elapsed_s, 1),
            "eta_s": None if eta is None else round(eta), "running_ids": running}


def run_grid(spec: ExperimentSpec, backend, store: ResultStore, context: dict[str, str], *,
             progress: Progress | None = None, should_stop: Callable[[], bool] | None = None,
             plan: bool = False) -> dict[str, Any]:
    """Run every task of ``spec``; returns {task id: {"status", "result"|"error", "attempts", "key", "params", ...}}.
    When ``should_stop()`` turns true no new task starts; the running ones finish and are recorded, and the tasks
    not reached are absent from the result (a rerun continues with them). With ``plan`` nothing runs: a task that
    would run is ``planned``, and so is every task that depends on one."""
    tasks = expand(spec, Path(context["agents_root"]))
    by_id = {t.id: t for t in tasks}
    state: dict[str, dict[str, Any]] = {}
    keys: dict[str, str] = {}
    running: dict[Future, str] = {}
    attempts: dict[str, int] = {}
    durations: list[float] = []
    started = time.monotonic()

    def identity(task_id: str) -> str:
        result = state[task_id].get("result") or {}
        return str(result.get("weights_sha256") or keys[task_id])

    def record(task: Task, status: str, **fields_: Any) -> None:
        store.record(keys[task.id], spec=spec.name, task_id=task.id, kind=task.kind, params=task.params,
                     status=status, attempts=attempts.get(task.id, 0), **fields_)

    def report() -> None:
        if progress is not None:
            progress(_progress_event(state, len(tasks), sorted(running.values()), durations, backend.workers,
                                     time.monotonic() - started))

    def schedule() -> None:
        """Settle what can be settled without running (blocked, reused, stored) and submit what is ready."""
        for task in tasks:  # dependencies come first, so one pass settles chains
            if task.id in state or task.id in running.values():
                continue
            dep_states = [state.get(d, {}).get("status") for d in task.deps]
            if any(s in ("failed", "blocked") for s in dep_states):
                state[task.id] = {"status": "blocked", "attempts": 0, "error": "a task it depends on failed: " +
                                  ", ".join(d for d in task.deps if state[d]["status"] != "done")}
                continue
            if "planned" in dep_states:
                state[task.id] = {"status": "planned", "attempts": 0, "after": [
                    d for d in task.deps if state[d]["status"] == "planned"]}
                continue
            if not all(s == "done" for s in dep_states):
                continue
            keys[task.id] = task_key(task, {d: identity(d) for d in task.deps})
            stored = settled(task, spec, context) or store.done(keys[task.id])
            if stored is not None:
                state[task.id] = {"status": "done", "result": stored, "attempts": 0, "skipped": True}
            elif plan:
                state[task.id] = {"status": "planned", "attempts": 0}
            elif len(running) < backend.workers and not (should_stop is not None and should_stop()):
                attempts[task.id] = attempts.get(task.id, 0) + 1
                running[backend.submit(task.kind, task.params, context)] = task.id

    report()
    while True:
        schedule()
        if not running:
            break
        finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for future in finished:
            task = by_id[running.pop(future)]
            try:
                result = future.result()
            except Exception as error:  # noqa: BLE001 - a task's failure is recorded, the grid goes on
                if attempts[task.id] < spec.max_attempts:
                    continue  # not settled: the next schedule() submits it again
                message = f"{type(error).__name__}: {error}"
                state[task.id] = {"status": "failed", "error": message, "attempts": attempts[task.id],
                                  "traceback": "".join(traceback.format_exception(error))[-4000:]}
                record(task, "failed", error=message)
            else:
                durations.append(float(result.get("seconds", 0.0)))
                state[task.id] = {"status": "done", "result": result, "attempts": attempts[task.id]}
                record(task, "done", result=result)
        report()
    report()
    return {task_id: {**entry, "key": keys.get(task_id), "params": by_id[task_id].params}
            for task_id, entry in state.items()}
