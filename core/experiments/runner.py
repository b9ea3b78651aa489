"""Run a grid: expand the spec, skip tasks whose result is stored under the same key, run the rest on a backend in
dependency order (as many at once as the backend has workers), retry a failed task up to ``max_attempts`` times,
then report it and block only what depends on it.

Keys are content addresses computed when a task's dependencies are done: its kind and parameters, and for each
dependency the weights digest of the agent it produced (train, defend) or its own key. A rerun therefore skips
exactly what nothing changed for, and an agent that is reused because it already exists (``reuse``) is read from
its sidecar without running anything; replacing its checkpoint changes everything downstream.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, wait
from pathlib import Path
from typing import Any

from core.agents.checkpoint import agent_paths
from core.experiments.spec import ExperimentSpec
from core.experiments.store import ResultStore
from core.experiments.tasks import Task, expand, task_key

Progress = Callable[[dict[str, Any]], None]


def existing_agent(task: Task, agents_root: Path) -> dict[str, Any] | None:
    """The result of a train or defend task whose agent already exists and may be reused, else None. It carries the
    agent's own training budget (its sidecar's ``steps``), which need not be the spec's: the report shows it."""
    if task.kind not in ("train", "defend") or not task.params.get("reuse"):
        return None
    weights, sidecar = agent_paths(task.params["agent"], root=agents_root)
    if not (weights.is_file() and sidecar.is_file()):
        return None
    meta = json.loads(sidecar.read_text())
    return {"agent": task.params["agent"], "reused": True, "evaluation": meta.get("evaluation"),
            "weights_sha256": meta.get("weights_sha256"), "steps": meta.get("steps"), "seconds": 0.0}


def run_grid(spec: ExperimentSpec, backend, store: ResultStore, context: dict[str, str], *,
             progress: Progress | None = None, should_stop: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Run every task of ``spec``; returns {task id: {"status", "result"|"error", "attempts", "key", ...}}.
    When ``should_stop()`` turns true no new task starts; the running ones finish and are recorded, and the tasks
    not reached are absent from the result (a rerun continues with them)."""
    tasks = expand(spec)
    by_id = {t.id: t for t in tasks}
    agents_root = Path(context["agents_root"])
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
        if progress is None:
            return
        counts = {s: sum(1 for v in state.values() if v["status"] == s) for s in ("done", "failed", "blocked")}
        remaining = len(tasks) - sum(counts.values()) - len(running)
        eta = None
        if durations:
            eta = (remaining + len(running)) * (sum(durations) / len(durations)) / max(backend.workers, 1)
        progress({**counts, "running": len(running), "pending": remaining, "total": len(tasks),
                  "elapsed_s": round(time.monotonic() - started, 1), "eta_s": None if eta is None else round(eta),
                  "running_ids": sorted(running.values())})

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
            if not all(s == "done" for s in dep_states):
                continue
            keys[task.id] = task_key(task, {d: identity(d) for d in task.deps})
            reused = existing_agent(task, agents_root)
            stored = reused or store.done(keys[task.id])
            if stored is not None:
                state[task.id] = {"status": "done", "result": stored, "attempts": 0, "skipped": True}
                continue
            if len(running) < backend.workers and not (should_stop is not None and should_stop()):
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
    return {task_id: {**entry, "key": keys.get(task_id)} for task_id, entry in state.items()}
