"""The dashboard's application service: one object shared by the REST routes and the viser scene.

It owns the loaded agents, the attack cache and the database, and serialises the torch work behind one lock (viser
callbacks run on a thread pool, FastAPI's sync routes on another; two cores gain nothing from running two evaluations
at once). Every method validates its input and raises ``NotFound`` or ``ValueError`` naming the problem before it
changes anything; the REST layer maps them to 404 and 422.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

import torch
from sqlalchemy import select

from app.db import (
    AttackRow,
    EvaluationRow,
    JobRow,
    ScenarioRow,
    TrajectoryRow,
    TrueDropRow,
    make_engine,
    make_sessionmaker,
)
from app.queue import ComputeQueue
from app.service_attacks import AttackVariants
from app.settings import Settings
from core.agents.checkpoint import AGENT_ID
from core.agents.network import ActorCritic
from core.agents.registry import list_agents, load_agent, locate_agent
from core.agents.scripted import ScriptedPair
from core.attack.config import AttackConfig
from core.attack.document import AttackResult
from core.attack.engine import attack_model
from core.attack.ground_truth import FAST_GAMES, FAST_STEPS, unit_drops
from core.attack.results import document_path, document_summary
from core.attack.scoring import UnitScores
from core.errors import Refused
from core.eval import Recording, evaluate
from core.paths import set_user_root, user_agents_root
from core.sim.interop import state_to_dicts
from core.sim.kitchen_check import check_kitchen
from core.sim.layout import Layout
from core.sim.layout_files import parse_layout_file
from core.sim.layouts import (
    LAYOUT_NAMES,
    PAPER_LAYOUTS,
    SOURCE_DRAWN,
    describe_layout,
    import_layout_file,
    layout_names,
    load_layout,
    save_user_layout,
)
from core.sim.perturb import (
    UnitPerturbation,
    apply_perturbations,
    enumerate_unit_perturbations,
    units_from_json,
    validate_perturbations,
)
from core.sim.render import frame_json
from core.sim.state import State, initial_state
from core.sim.trajectory_files import (
    infer_joint_actions,
    known_layout,
    load_overcooked_json,
    trajectory_to_overcooked,
)

JOB_AGENT = re.compile(r"^job-(?P<job>\d+):(?P<agent>.+)$")
SCRIPTED = "scripted-s0"  # ``<layout>/scripted-s0``: the scripted chef pair of core.agents.scripted, on every layout
ATTACK_TRAJECTORIES = 20
ATTACK_TRAJECTORY_STEPS = 800
AGENT_LISTING_RECHECK_S = 0.25


class NotFound(LookupError):
    """An id that names nothing (agent, layout, scenario, trajectory, job)."""


def get_row(session, table, row_id: int, what: str):
    """The row ``row_id`` of ``table``, or ``NotFound`` naming it."""
    row = session.get(table, row_id)
    if row is None:
        raise NotFound(f"unknown {what} {row_id}")
    return row


def job_dir(data_dir: Path, job_id: int) -> Path:
    """A job's folder: its work (``work/``), the agent it made (``agents/``), its report."""
    return data_dir / "jobs" / str(job_id)


def encode_frames(states: Sequence[State]) -> bytes:
    """The states of one game, compressed: zlib of ``{field: {dtype, nested lists}}`` of the concatenated batch."""
    batch = State.cat(list(states))
    data = {f.name: {"dtype": str(getattr(batch, f.name).dtype).removeprefix("torch."),
                     "values": getattr(batch, f.name).tolist()} for f in fields(State)}
    return zlib.compress(json.dumps(data).encode(), 6)


def decode_frames(blob: bytes) -> State:
    data = json.loads(zlib.decompress(blob))
    return State(**{name: torch.tensor(field["values"], dtype=getattr(torch, field["dtype"]))
                    for name, field in data.items()})


def layout_summary(name: str) -> dict[str, Any]:
    layout = load_layout(name)
    return {
        "name": name, "width": layout.width, "height": layout.height, "paper": name in PAPER_LAYOUTS,
        "builtin": name in LAYOUT_NAMES,
        "rows": list(layout.rows), "pots": [list(c) for c in layout.pots],
        "reachable_counters": [list(c) for c in layout.reachable_counters],
        "reachable_pots": [list(c) for c in layout.reachable_pots],
        "units": len(enumerate_unit_perturbations(layout)), "provenance": describe_layout(name),
    }


def live_attack_json(result: AttackResult, seconds: float) -> dict[str, Any]:
    """The dashboard's attack (``AttackPublic``, the attack cache's row) from a first-order ``AttackResult``: every
    unit's J, frequency and filter flag, and the k strongest states with their summed J (or why there is none)."""
    config, ours = result.config, result.methods["first-order"]
    document = {
        "agent": result.agent, "layout": result.layout, "budget": config.budget, "k": config.k, "seed": config.seed,
        "trajectories": config.trajectories, "trajectory_steps": config.trajectory_steps, "p_freq": config.p_freq,
        "clean_trajectory_score": result.clean_trajectory_score, "units": [u.to_json() for u in result.units],
        "top_states": [{"units": [u.to_dict() for u in state.units], "summed_j": summed}
                       for state, summed in zip(ours.states, ours.summed_j or [], strict=True)],
        "combination": ours.combination, "seconds": round(seconds, 3),
    }
    if ours.no_state is not None:  # e.g. every unit dropped by the frequency filter: say why rather than show nothing
        document["no_state"] = ours.no_state
    return document


class AppService(AttackVariants):
    """Simulator, agents, attack engine and persistence behind one validated interface."""

    def __init__(self, settings: Settings):
        self.settings = settings
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        set_user_root(settings.data_dir)  # imported agents and kitchens live in the dashboard's folder, as for the CLI
        self.engine = make_engine(settings.resolved_database_url)
        self.sessions = make_sessionmaker(self.engine)
        self.lock = ComputeQueue(max_waiting=settings.max_queued, per_viewer=settings.max_queued_per_viewer)
        self._models: dict[str, tuple[ActorCritic, dict[str, Any], float]] = {}
        self._agents_cache: tuple[tuple, list[dict[str, Any]]] | None = None
        self._agents_checked = 0.0
        self._agents_lock = threading.Lock()
        self._agents_json: dict[str | None, bytes] = {}
        self._catalogue_listeners: list[Callable[[], None]] = []
        self.jobs = None  # set by app.jobs.JobManager when the service runs jobs
        self.workspaces = None  # set by app.workspaces.Workspaces: every viewer's kitchen
        self.access = None  # set by app.main.create_app: the token and the read-only mode (app.access)
        self._init_variants()

    # ------------------------------------------------------------------ layouts

    def layouts(self) -> list[dict[str, Any]]:
        return [layout_summary(name) for name in layout_names()]

    def layout(self, name: str) -> Layout:
        names = layout_names()
        if name not in names:
            raise NotFound(f"unknown layout {name!r}; choose from {list(names)}")
        return load_layout(name)

    # ------------------------------------------------------------------ agents

    def job_agents_root(self, job_id: int) -> Path:
        return job_dir(self.settings.data_dir, job_id) / "agents"

    def resolve_agent(self, agent_id: str) -> tuple[Path, str]:
        """(checkpoint root, plain id) of a shipped or imported agent ``<layout>/<name>`` or a job's
        ``job-<n>:<layout>/<name>``. Agents are named by id only: nothing in a request becomes a path unchecked."""
        root, plain, _ = self._locate(agent_id)
        return root, plain

    def _locate(self, agent_id: str) -> tuple[Path, str, Path]:
        """``resolve_agent``'s (root, plain id) and the agent's sidecar path, found with one lookup."""
        match = JOB_AGENT.match(agent_id)
        root, plain = (self.job_agents_root(int(match["job"])), match["agent"]) if match else (
            self.settings.checkpoint_root, agent_id)
        if not AGENT_ID.match(plain):
            raise NotFound(f"unknown agent {agent_id!r}: ids look like 'cross/sp-s0' or 'job-3:cross/bat_sp-s0'")
        try:
            found, sidecar = locate_agent(plain, root=root)
        except Refused:
            raise NotFound(f"unknown agent {agent_id!r}") from None
        if found != root and match:
            raise NotFound(f"unknown agent {agent_id!r}")
        return found, plain, sidecar

    def _sidecar_stamp(self, agent_id: str) -> int:
        return self._locate(agent_id)[2].stat().st_mtime_ns

    def _agents_stamp(self, done_jobs: Sequence[int]) -> tuple:
        """What the agent listing depends on: every sidecar's mtime under the shipped, imported and job-made roots,
        and the layouts (each has its scripted pair)."""
        roots = [self.settings.checkpoint_root, user_agents_root()] + [self.job_agents_root(j) for j in done_jobs]
        stamp = [tuple(done_jobs), layout_names()]
        for root in roots:
            if not root.is_dir():
                continue
            for folder in os.scandir(root):
                if folder.is_dir():
                    stamp.extend((entry.path, entry.stat().st_mtime_ns) for entry in os.scandir(folder.path)
                                 if entry.name.endswith(".json"))
        return tuple(stamp)

    def agents(self, *, layout: str | None = None) -> list[dict[str, Any]]:
        """Shipped and job-made agents. Cached until a sidecar or the set of finished jobs changes; that is looked
        at (0.3 ms) at most every ``AGENT_LISTING_RECHECK_S``, so a new agent shows up within that time."""
        with self._agents_lock:
            return self._agents_locked(layout)

    def _agents_locked(self, layout: str | None) -> list[dict[str, Any]]:
        now = time.monotonic()
        cached = self._agents_cache
        if cached is None or now - self._agents_checked >= AGENT_LISTING_RECHECK_S:
            with self.engine.connect() as connection:  # a bare connection: cheaper than an ORM session
                done_ids = list(connection.execute(select(JobRow.id).where(JobRow.status == "done")
                                                   .order_by(JobRow.id)).scalars())
            stamp = self._agents_stamp(done_ids)
            if cached is None or cached[0] != stamp:
                cached = (stamp, self._list_agents(done_ids))
                self._agents_cache = cached
                self._agents_json.clear()
            self._agents_checked = now
        return [a for a in cached[1] if layout is None or a["layout"] == layout]

    def agents_json(self, *, layout: str | None = None) -> bytes:
        """``agents(layout=...)`` serialised, cached with it (the REST listing answers with these bytes)."""
        with self._agents_lock:
            rows = self._agents_locked(layout)
            data = self._agents_json.get(layout)
            if data is None:
                data = self._agents_json[layout] = json.dumps(rows).encode()
            return data

    def _list_agents(self, done_ids: Sequence[int]) -> list[dict[str, Any]]:
        found = [{**a, "source": "shipped"} for a in list_agents(root=self.settings.checkpoint_root)]
        # Imported agents; black-box Python policies are left out: loading one runs its code (CLI only).
        found += [{**a, "source": "imported"} for a in list_agents(root=user_agents_root())
                  if a.get("format") != "python"]
        for job_id in done_ids:
            for agent in list_agents(root=self.job_agents_root(job_id)):
                found.append({**agent, "id": f"job-{job_id}:{agent['id']}", "source": f"job {job_id}"})
        rows = []
        found.extend({"id": f"{name}/{SCRIPTED}", "layout": name, "algorithm": "scripted", "seed": 0,
                      "source": "built-in"} for name in layout_names())
        for agent in found:
            rows.append({
                "id": agent["id"], "layout": agent.get("layout"), "algorithm": agent.get("algorithm"),
                "seed": agent.get("seed"), "steps": agent.get("steps"), "source": agent["source"],
                "partner_checkpoint": agent["id"].endswith(("-init", "-mid")),
                "parent": agent.get("parent"), "evaluation": agent.get("evaluation"),
                "format": agent.get("format", "batlab"), "error": agent.get("error"),
            })
        return rows

    def on_catalogue_change(self, listener: Callable[[], None]) -> None:
        """Call ``listener`` whenever this service adds an agent or a kitchen (the viser scene's pickers)."""
        self._catalogue_listeners.append(listener)

    def catalogue_changed(self) -> None:
        """An agent or a kitchen was added here: drop the cached listing (listed at once, not within
        ``AGENT_LISTING_RECHECK_S``) and tell the listeners."""
        with self._agents_lock:
            self._agents_cache = None
            self._agents_json.clear()
        for listener in list(self._catalogue_listeners):
            listener()

    @staticmethod
    def scripted_layout(agent_id: str) -> str | None:
        """The layout of a scripted-pair id, or None for any other id."""
        layout, _, name = agent_id.partition("/")
        return layout if name == SCRIPTED and layout in layout_names() else None

    def require_network(self, agent_id: str) -> None:
        if self.scripted_layout(agent_id) is not None:
            raise Refused(f"{agent_id} is the scripted chef pair, a planner with no policy network: it can be "
                             "evaluated and replayed, not attacked or defended")

    def model(self, agent_id: str) -> tuple[ActorCritic | ScriptedPair, dict[str, Any]]:
        layout = self.scripted_layout(agent_id)
        if layout is not None:
            return ScriptedPair(layout), {"layout": layout, "algorithm": "scripted", "seed": 0,
                                          "note": "the scripted chef pair (BFS planner), core.agents.scripted"}
        root, plain, sidecar = self._locate(agent_id)
        stamp = sidecar.stat().st_mtime_ns
        with self.lock:
            cached = self._models.get(agent_id)
            if cached is None or cached[2] != stamp:
                model, meta = load_agent(plain, root=root, allow_code=False)
                cached = (model.eval(), meta, stamp)
                self._models[agent_id] = cached
        return cached[0], cached[1]

    def partner_model(self, agent_id: str, partner: str) -> ActorCritic:
        """The policy network of ``partner`` for cross-play with ``agent_id``: both networks, one layout."""
        for side, name in (("agent", agent_id), ("partner", partner)):
            if self.scripted_layout(name) is not None:
                raise Refused(f"the {side} {name} is the scripted chef pair, which plays both chefs itself; "
                                 "cross-play pairs two policy networks")
        _, meta = self.model(agent_id)
        model, partner_meta = self.model(partner)
        if partner_meta["layout"] != meta["layout"]:
            raise Refused(f"partner {partner} plays {partner_meta['layout']!r}; agent {agent_id} plays "
                             f"{meta['layout']!r}")
        return model

    def agent(self, agent_id: str) -> dict[str, Any]:
        _, meta = self.model(agent_id)
        return {"id": agent_id, **meta}

    # ------------------------------------------------------------------ what users bring: agents and kitchens

    def import_agent(self, data: bytes, *, filename: str | None, layout: str, name: str,
                     options: dict[str, Any]) -> dict[str, Any]:
        """Check and store an uploaded ONNX or safetensors agent (``core.agents.imports``); returns its listing
        row. Python policies are refused: the dashboard never runs uploaded code. Nothing is stored on refusal."""
        from core.agents.imports.importer import ImportOptions, import_agent

        fmt = options.get("format") or None
        if fmt == "python" or Path(filename or "").suffix.lower() == ".py":
            raise Refused("the dashboard never runs uploaded code: Python policies are imported on the command line "
                          "(batlab agents import module:callable --format python --allow-code)")
        if len(data) > self.settings.max_upload_bytes:
            raise Refused(f"{filename or 'the upload'} is over the upload limit of "
                          f"{self.settings.max_upload_bytes / 2**20:g} MiB")
        if fmt not in (None, "onnx", "safetensors"):
            raise Refused(f"unknown agent format {fmt!r}; the dashboard imports onnx and safetensors files")
        with self.lock:
            sidecar = import_agent(data, layout=layout, name=name, options=ImportOptions(**{**options, "format": fmt}),
                                   filename=filename, made_by="dashboard")
        self.catalogue_changed()
        return next(a for a in self.agents() if a["id"] == sidecar["id"])

    def save_kitchen(self, name: str, rows: Sequence[str]) -> dict[str, Any]:
        """Store a kitchen drawn in the editor (every problem of ``grid_problems`` refuses it); usable at once."""
        layout = check_kitchen(rows, name=name)
        save_user_layout(layout, source={"format": SOURCE_DRAWN, "made_by": "dashboard"})
        self.catalogue_changed()
        return layout_summary(name)

    def import_layout(self, text: str, *, name: str | None, filename: str | None) -> dict[str, Any]:
        """Store an uploaded overcooked_ai ``.layout`` file as kitchen ``name`` (default: the file's stem), refused
        like a drawn one when no chef could ever deliver."""
        name = name or (Path(filename).stem if filename else None)
        if not name:
            raise Refused("give the kitchen a name (or the file's name)")
        check_kitchen(parse_layout_file(text, name=name).rows, name=name)
        import_layout_file(text, name=name, made_by="dashboard")
        self.catalogue_changed()
        return layout_summary(name)

    # ------------------------------------------------------------------ scenarios

    def check_units(self, layout_name: str, units: Any) -> list[UnitPerturbation]:
        """Parse and validate units for the clean start of ``layout_name`` within the budget."""
        layout = self.layout(layout_name)
        parsed = units_from_json(units)
        if len(parsed) > self.settings.budget:
            raise Refused(f"{len(parsed)} unit perturbations exceed the budget of {self.settings.budget}")
        validate_perturbations(layout, initial_state(layout), parsed)
        return parsed

    def start_state(self, layout_name: str, units: Sequence[UnitPerturbation]) -> State:
        layout = self.layout(layout_name)
        return apply_perturbations(layout, initial_state(layout), units)

    def create_scenario(self, layout: str, units: Any, *, name: str = "", source: str = "user",
                        comparison: dict[str, int] | None = None) -> dict[str, Any]:
        """Store a scenario; ``comparison``: the evaluation ids (clean, yours, attack) of a comparison of it."""
        parsed = self.check_units(layout, units)
        with self.sessions() as session:
            row = ScenarioRow(name=name, layout=layout, units=[u.to_dict() for u in parsed], source=source,
                              comparison=comparison)
            session.add(row)
            session.commit()
            return self._scenario_public(row)

    def update_scenario(self, scenario_id: int, units: Any, *, name: str | None = None) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, ScenarioRow, scenario_id, "scenario")
            parsed = self.check_units(row.layout, units)
            row.units = [u.to_dict() for u in parsed]
            if name is not None:
                row.name = name
            session.commit()
            return self._scenario_public(row)

    def _scenario_public(self, row: ScenarioRow) -> dict[str, Any]:
        layout = load_layout(row.layout)
        state = apply_perturbations(layout, initial_state(layout), units_from_json(row.units))
        return {"id": row.id, "name": row.name, "layout": row.layout, "units": row.units, "source": row.source,
                "budget": self.settings.budget, "comparison": row.comparison, "created": row.created.isoformat() + "Z",
                "state": state_to_dicts(layout, state)[0]}

    def scenario(self, scenario_id: int) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, ScenarioRow, scenario_id, "scenario")
            return self._scenario_public(row)

    def scenarios(self, *, layout: str | None = None) -> list[dict[str, Any]]:
        with self.sessions() as session:
            query = select(ScenarioRow).order_by(ScenarioRow.id)
            if layout is not None:
                query = query.where(ScenarioRow.layout == layout)
            return [self._scenario_public(r) for r in session.scalars(query).all()]

    def delete_scenario(self, scenario_id: int) -> None:
        with self.sessions() as session:
            row = get_row(session, ScenarioRow, scenario_id, "scenario")
            session.delete(row)
            session.commit()

    # ------------------------------------------------------------------ evaluations and trajectories

    def check_bounds(self, games: int, steps: int, max_games: int | None = None) -> None:
        max_games = max_games or self.settings.max_games
        if not 1 <= games <= max_games:
            raise Refused(f"games must be between 1 and {max_games}, got {games}")
        if not 1 <= steps <= self.settings.max_steps:
            raise Refused(f"steps must be between 1 and {self.settings.max_steps}, got {steps}")

    def evaluate(self, agent_id: str, *, scenario_id: int | None = None, units: Any = None, games: int = 32,
                 steps: int = 400, seed: int = 0, greedy: bool = False, max_games: int | None = None,
                 partner: str | None = None) -> dict[str, Any]:
        """Evaluate an agent from a scenario (or from explicit units, or the clean start), record game 0 as a
        trajectory, store both, and return the evaluation. ``max_games`` raises the bound for evaluation jobs.
        With ``partner`` (an agent id of the same layout) the game is cross-play: the agent on chef 0 in the even
        games and chef 1 in the odd ones (core.eval), the recorded game 0 with the agent on chef 0."""
        self.check_bounds(games, steps, max_games)
        model, meta = self.model(agent_id)
        layout_name = meta["layout"]
        partner_model = None if partner is None else self.partner_model(agent_id, partner)
        if scenario_id is not None and units is not None:
            raise Refused("give a scenario_id or units, not both")
        if scenario_id is not None:
            scenario = self.scenario(scenario_id)
            if scenario["layout"] != layout_name:
                raise Refused(f"scenario {scenario_id} is on {scenario['layout']!r}; agent {agent_id} plays "
                                 f"{layout_name!r}")
            units = scenario["units"]
        parsed = self.check_units(layout_name, units or [])
        layout = load_layout(layout_name)
        state = self.start_state(layout_name, parsed)
        with self.lock:
            started = time.perf_counter()
            result = evaluate(model, layout, games=games, steps=steps, start_states=[state], seed=seed,
                              greedy=greedy, record=True, partner=partner_model)
            seconds = time.perf_counter() - started
        assert result.recorded is not None
        unit_dicts = [u.to_dict() for u in parsed]
        with self.sessions() as session:
            trajectory = TrajectoryRow(agent=agent_id, partner=partner, layout=layout_name, units=unit_dicts,
                                       seed=seed, steps=steps, rewards=result.recorded.rewards,
                                       frames=encode_frames(result.recorded.states),
                                       actions=[list(a) for a in result.recorded.actions])
            session.add(trajectory)
            session.flush()
            row = EvaluationRow(agent=agent_id, partner=partner, layout=layout_name, scenario_id=scenario_id,
                                units=unit_dicts, games=games, steps=steps, seed=seed, greedy=int(greedy),
                                mean=result.mean, se=result.se, seconds=seconds, trajectory_id=trajectory.id)
            session.add(row)
            session.commit()
            return self._evaluation_public(row)

    @staticmethod
    def _evaluation_public(row: EvaluationRow) -> dict[str, Any]:
        return {"id": row.id, "agent": row.agent, "partner": row.partner, "layout": row.layout,
                "scenario_id": row.scenario_id, "units": row.units, "games": row.games, "steps": row.steps,
                "seed": row.seed,
                "greedy": bool(row.greedy), "mean": row.mean, "se": row.se, "seconds": round(row.seconds, 3),
                "trajectory_id": row.trajectory_id, "created": row.created.isoformat() + "Z"}

    def evaluation(self, evaluation_id: int) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, EvaluationRow, evaluation_id, "evaluation")
            return self._evaluation_public(row)

    def evaluations(self, *, scenario_id: int | None = None, agent: str | None = None) -> list[dict[str, Any]]:
        with self.sessions() as session:
            query = select(EvaluationRow).order_by(EvaluationRow.id)
            if scenario_id is not None:
                query = query.where(EvaluationRow.scenario_id == scenario_id)
            if agent is not None:
                query = query.where(EvaluationRow.agent == agent)
            return [self._evaluation_public(r) for r in session.scalars(query).all()]

    def trajectory(self, trajectory_id: int) -> dict[str, Any]:
        with self.sessions() as session:
            row = get_row(session, TrajectoryRow, trajectory_id, "trajectory")
            cumulative, total = [], 0
            for reward in row.rewards:
                total += reward
                cumulative.append(total)
            return {"id": row.id, "agent": row.agent, "partner": row.partner, "layout": row.layout,
                    "units": row.units, "seed": row.seed, "steps": row.steps, "total": total,
                    "score_so_far": [0] + cumulative}

    def frames(self, trajectory_id: int, *, start: int = 0, stop: int | None = None) -> list[dict[str, Any]]:
        """Frames ``start..stop-1`` (frame t is the state before step t; frame ``steps`` is the end)."""
        with self.sessions() as session:
            row = get_row(session, TrajectoryRow, trajectory_id, "trajectory")
            blob, layout_name, steps, rewards = row.frames, row.layout, row.steps, row.rewards
        stop = steps + 1 if stop is None else stop
        if not 0 <= start < stop <= steps + 1:
            raise Refused(f"frames must satisfy 0 <= start < stop <= {steps + 1}, got start={start}, stop={stop}")
        layout = load_layout(layout_name)
        states = decode_frames(blob)
        score = sum(rewards[:start])
        out = []
        for t in range(start, stop):
            frame = frame_json(layout, states, t)
            frame["score_so_far"] = score
            out.append(frame)
            if t < steps:
                score += rewards[t]
        return out

    def trajectory_overcooked(self, trajectory_id: int) -> dict[str, Any]:
        """A stored game as an overcooked_ai trajectory (core.sim.trajectory_files); a game stored before actions
        were kept gets joint actions reconstructed from its states (they replay it exactly)."""
        with self.sessions() as session:
            row = get_row(session, TrajectoryRow, trajectory_id, "trajectory")
            layout, states = load_layout(row.layout), decode_frames(row.frames)
            actions, rewards = row.actions, row.rewards
            metadata = {"source": "batlab", "trajectory_id": row.id, "agent": row.agent, "partner": row.partner,
                        "units": row.units, "seed": row.seed,
                        "actions": "recorded" if actions is not None else "reconstructed from the states"}
        if actions is None:
            actions = infer_joint_actions(layout, states, rewards)
        return trajectory_to_overcooked(layout, states, actions, rewards, metadata=metadata, horizon=len(rewards))

    def import_trajectory(self, document: str | bytes, *, episode: int | None = None) -> dict[str, Any]:
        """Store an overcooked_ai trajectory JSON document (checked by core.sim.trajectory_files, on a kitchen
        batlab knows) for replay; nothing is stored when it is refused."""
        file_layout, states, actions, rewards, _ = load_overcooked_json(document, episode=episode)
        layout = known_layout(file_layout)
        with self.sessions() as session:
            row = TrajectoryRow(agent="imported", partner=None, layout=layout.name, units=[], seed=0,
                                steps=len(rewards), rewards=rewards, frames=encode_frames([states]),
                                actions=[list(a) for a in actions])
            session.add(row)
            session.commit()
            trajectory_id = row.id
        return self.trajectory(trajectory_id)

    # ------------------------------------------------------------------ published results

    def published_attacks(self) -> list[dict[str, Any]]:
        """Every shipped agent's attack document, summarised without start states (see ``published_attack``); a
        document that cannot be read is listed with its path and error, one of an agent not shipped is left out."""
        shipped = {a["id"]: a for a in list_agents(root=self.settings.checkpoint_root)}
        out = []
        for path in sorted(Path(self.settings.attack_documents).glob("*/attack.json")):
            try:
                document = self._read_attack_document(path)
            except RuntimeError as error:  # listed with its error, as an unreadable sidecar is in the agent listing
                out.append({"agent": None, "path": str(path), "error": str(error)})
                continue
            agent = shipped.get(document.agent)
            if agent is not None and document_path(agent["id"], self.settings.attack_documents) == path:
                out.append(document_summary(document, weights_sha256=agent.get("weights_sha256"), with_states=False))
        return out

    def published_attack(self, agent_id: str) -> dict[str, Any]:
        """The shipped attack document of a shipped agent, summarised: every method's score (the paper's Random,
        Random_F, Transfer and our attack, the search attack), its start states, Spearman(J, true drop), and
        ``current``: whether it was computed on the weights served now."""
        self.require_network(agent_id)
        root, plain = self.resolve_agent(agent_id)
        if root != self.settings.checkpoint_root:
            raise NotFound(f"no published attack results for {agent_id!r}: they exist for shipped agents only")
        path = document_path(plain, self.settings.attack_documents)
        if not path.is_file():
            raise NotFound(f"no published attack results for {agent_id!r} yet (scripts/attack_all.sh writes them)")
        weights_sha256 = self.agent(agent_id).get("weights_sha256")
        return document_summary(self._read_attack_document(path), weights_sha256=weights_sha256)

    @staticmethod
    def _read_attack_document(path: Path) -> AttackResult:
        """The attack document at ``path``; RuntimeError (a published file is ours, not the user's) otherwise."""
        try:
            return AttackResult.read(path)
        except ValueError as error:
            raise RuntimeError(str(error)) from error

    # ------------------------------------------------------------------ attacks

    def cached_attacks(self, *, agent: str | None = None) -> list[dict[str, Any]]:
        """The stored attack results (the cache): which agent, settings and when; no unit lists."""
        with self.sessions() as session:
            query = select(AttackRow).order_by(AttackRow.id)
            if agent is not None:
                query = query.where(AttackRow.agent == agent)
            return [{"agent": r.agent, "layout": r.document["layout"], "budget": r.document["budget"],
                     "k": r.document["k"], "seed": r.document["seed"], "trajectories": r.document["trajectories"],
                     "trajectory_steps": r.document["trajectory_steps"], "seconds": r.document["seconds"],
                     "created": r.created.isoformat() + "Z"} for r in session.scalars(query).all()]

    def attack(self, agent_id: str, *, budget: int | None = None, k: int = 10, seed: int = 0,
               trajectories: int = ATTACK_TRAJECTORIES, trajectory_steps: int | None = None, exact: bool = False,
               progress: Callable[[str], None] | None = None) -> dict[str, Any]:
        """Every unit's first-order J, frequency and filter flag (and J_exact with ``exact``: 5-30 s more), and the
        k strongest states within the budget; cached in the database per agent file and settings. Trajectories are
        20 x 800 steps by default (the attack issue's protocol), shortened to ``max_steps`` where that is lower.
        Another budget reuses the units scored before (J does not depend on the budget) and only combines them."""
        budget = self.settings.budget if budget is None else budget
        if trajectory_steps is None:
            trajectory_steps = min(ATTACK_TRAJECTORY_STEPS, self.settings.max_steps)
        if not 1 <= budget <= self.settings.budget:
            raise Refused(f"budget must be between 1 and {self.settings.budget}, got {budget}")
        if not 1 <= k <= 50:
            raise Refused(f"k must be between 1 and 50, got {k}")
        if not 1 <= trajectories <= 50 or not 1 <= trajectory_steps <= self.settings.max_steps:
            raise Refused(f"trajectories must be 1..50 and trajectory_steps 1..{self.settings.max_steps}")
        self.require_network(agent_id)
        model, meta = self.model(agent_id)
        stamp = self._sidecar_stamp(agent_id)
        key = f"{agent_id}|{stamp}|b{budget}|k{k}|s{seed}|n{trajectories}x{trajectory_steps}" + ("|exact" * exact)
        with self.sessions() as session:
            cached = session.scalars(select(AttackRow).where(AttackRow.key == key)).first()
            if cached is not None:
                return {**cached.document, "cached": True}
        config = AttackConfig(budget=budget, k=k, seed=seed, trajectories=trajectories,
                              trajectory_steps=trajectory_steps)
        layout = load_layout(meta["layout"])
        with self.lock:
            started = time.perf_counter()
            scores = self.known_unit_scores(agent_id, stamp, config, exact=exact)  # J does not depend on the budget
            if scores is not None and progress is not None:
                progress("combining the units scored before (at another budget) for this budget")
            result = attack_model(model, layout, config, agent_id=agent_id, meta=meta, evaluate_states=False,
                                  methods=("first-order", "exact") if exact else ("first-order",), progress=progress,
                                  scores=scores)
            seconds = time.perf_counter() - started
        if scores is None:
            self.remember_unit_scores(agent_id, stamp, config, UnitScores.from_scored(
                result.units, clean_trajectory_score=result.clean_trajectory_score))
        document = live_attack_json(result, seconds)
        with self.sessions() as session:
            if session.scalars(select(AttackRow).where(AttackRow.key == key)).first() is None:
                session.add(AttackRow(key=key, agent=agent_id, document=document))
                session.commit()
        return {**document, "cached": False}

    def true_drops(self, agent_id: str, *, units: Any = None, games: int | None = None, steps: int | None = None,
                   seed: int = 0, progress: Callable[[float], None] | None = None) -> dict[str, Any]:
        """Every unit's true drop from the standard start (or from the start with ``units`` placed): the clean
        score minus the score from the start with the unit, ``games`` x ``steps`` paired games (the fast protocol,
        core.attack.ground_truth: 16 x 800 by default, or ``max_games`` x ``max_steps`` where lower), with its
        paired s.e.; cached
        per agent file, start and protocol. ``progress(fraction)`` follows the games played."""
        self.require_network(agent_id)
        model, meta = self.model(agent_id)
        games = min(FAST_GAMES, self.settings.max_games) if games is None else games
        steps = min(FAST_STEPS, self.settings.max_steps) if steps is None else steps
        self.check_bounds(games, steps)
        layout_name = meta["layout"]
        placed = [u.to_dict() for u in self.check_units(layout_name, units or [])]
        start = json.dumps(sorted(placed, key=lambda u: (u["kind"], u["x"], u["y"])), separators=(",", ":"))
        start_hash = hashlib.sha256(start.encode()).hexdigest()[:16]  # any number of units within the key's length
        key = f"true-drops|{agent_id}|{self._sidecar_stamp(agent_id)}|g{games}x{steps}|s{seed}|start-{start_hash}"
        with self.sessions() as session:
            cached = session.scalars(select(TrueDropRow).where(TrueDropRow.key == key)).first()
            if cached is not None:
                return {**cached.document, "cached": True}
        layout = load_layout(layout_name)
        base = self.start_state(layout_name, units_from_json(placed))
        with self.lock:
            measured = unit_drops(model, layout, enumerate_unit_perturbations(layout, base), start_state=base,
                                  games=games, steps=steps, seed=seed, progress=progress)
        document = {"agent": agent_id, "layout": layout_name, "start_units": placed, **measured.to_json()}
        with self.sessions() as session:
            if session.scalars(select(TrueDropRow).where(TrueDropRow.key == key)).first() is None:
                session.add(TrueDropRow(key=key, agent=agent_id, document=document))
                session.commit()
        return {**document, "cached": False}

    # ------------------------------------------------------------------ games people play (app.play)

    def store_game(self, *, agent: str, partner: str | None, layout: str, units: Sequence[dict[str, Any]],
                   seed: int, recording: Recording) -> dict[str, Any]:
        """Store one finished game (a person's beside an agent, app.play) as a trajectory in one transaction, as
        ``evaluate`` stores its recorded game: ``agent`` played chef 0 and ``partner`` chef 1."""
        if len(recording.states) != len(recording.rewards) + 1:
            raise Refused(f"a game of {len(recording.rewards)} steps has {len(recording.states)} states, not "
                          f"{len(recording.rewards) + 1}: it is not finished")
        self.check_units(layout, list(units))
        with self.sessions() as session:
            row = TrajectoryRow(agent=agent, partner=partner, layout=layout, units=list(units), seed=seed,
                                steps=len(recording.rewards), rewards=recording.rewards,
                                frames=encode_frames(recording.states), actions=[list(a) for a in recording.actions])
            session.add(row)
            session.commit()
            trajectory_id = row.id
        return self.trajectory(trajectory_id)
