"""Where tasks run: inline, a local process pool (default) or Ray. Each takes ``execute``'s plain arguments and hands
back futures (``concurrent.futures.Future``), so the runner does not know which one it drives."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

from core.errors import Refused
from core.experiments.execute import execute


class InlineBackend:
    """Tasks run one at a time in this process (the dashboard's grid jobs, already in a worker process of their
    own, and debugging). ``submit`` returns a finished future."""

    name = "inline"
    workers = 1

    def submit(self, kind: str, params: dict[str, Any], context: dict[str, str]) -> Future:
        future: Future = Future()
        try:
            future.set_result(execute(kind, params, context))
        except Exception as error:  # noqa: BLE001 - handed to the runner like a pool's failure
            future.set_exception(error)
        return future

    def close(self) -> None:
        pass


class NoRunBackend:
    """Runs nothing: for plans (``run_grid(plan=True)``) and for checks that everything is settled already, where
    running a task is a bug. ``submit`` raises, naming the task."""

    name = "none"
    workers = 1

    def submit(self, kind: str, params: dict[str, Any], context: dict[str, str]) -> Future:
        raise RuntimeError(f"a {kind} task of {params.get('agent')} was about to run on the no-run backend")

    def close(self) -> None:
        pass


class LocalBackend:
    """``workers`` spawned processes (each task sets its own torch threads)."""

    name = "local"

    def __init__(self, workers: int = 1):
        if workers < 1:
            raise Refused(f"workers must be at least 1, got {workers}")
        self.workers = workers
        self.pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, kind: str, params: dict[str, Any], context: dict[str, str]) -> Future:
        return self.pool.submit(execute, kind, params, context)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    """Ray tasks: ``address`` of a cluster (``"auto"``: the cluster this machine has joined with ``ray start``), or
    ``"local"`` for a local Ray (``num_cpus`` CPUs). Training tasks ask for a GPU when the cluster has one."""

    name = "ray"

    def __init__(self, address: str = "local", *, num_cpus: int | None = None):
        try:
            import ray
        except ImportError as error:
            raise Refused("the Ray backend needs ray: pip install 'ray[default]'") from error
        self.ray = ray
        if not ray.is_initialized():
            if address == "local":
                ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.gpus = int(ray.cluster_resources().get("GPU", 0))
        self._remote = ray.remote(execute)

    def submit(self, kind: str, params: dict[str, Any], context: dict[str, str]) -> Future:
        options: dict[str, Any] = {"num_cpus": 1, "max_retries": 0}
        if kind == "train" and self.gpus:
            options["num_gpus"] = 1
            context = {**context, "device": "cuda"}
        return self._remote.options(**options).remote(kind, params, context).future()

    def close(self) -> None:
        self.ray.shutdown()
