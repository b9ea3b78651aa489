"""Play it yourself: games a person plays beside an agent, ticked at a fixed rate, stored when they end.

A ``PlaySession`` wraps one ``core.play.HumanGame`` with a bounded FIFO of key presses: every tick consumes at most
one queued press (none queued: the chef stays), so presses faster than the tick rate are played on the following
ticks, neither lost nor doubled, up to the bound; presses beyond it are dropped and counted. ``subscribe(fn)`` calls
``fn`` with every frame (the scene shows the live game with it). The ``PlayManager`` (one per service:
``play_manager(service)``) starts sessions from a start message, bounds how many run at once, and when a game ends
stores it as a trajectory and sets it beside the agent's own score on the same kitchen ("you + agent" vs
"agent + agent"). A game that does not end (a disconnect, a stop) stores nothing.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import weakref
from collections import deque
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import torch

from app.service import AppService
from core.errors import Refused
from core.play import ACTION_NAMES, HumanGame, human_action
from core.sim.constants import Action
from core.sim.layouts import load_layout

LOG = logging.getLogger("batlab.play")

HUMAN = "human"
"""The name a person plays under in a stored trajectory (its ``agent`` is chef 0, its ``partner`` chef 1)."""
DEFAULT_TICK_HZ = 6.0
TICK_HZ_BOUNDS = (1.0, 15.0)
DEFAULT_QUEUE = 8
MAX_QUEUE = 64
DEFAULT_STEPS = 400
COMPARISON_GAMES = 16
"""Games of the agent + agent evaluation each finished game is set beside (fewer where ``max_games`` is lower)."""
COMPARISON_CACHE = 256
START_FIELDS = ("type", "agent", "partner", "layout", "units", "human_index", "steps", "tick_hz", "queue", "seed",
                "workspace", "workspace_key")

Frame = dict[str, Any]
Listener = Callable[[Frame], None]


def percentiles(values: list[float]) -> dict[str, float]:
    """Nearest-rank p50 and p95 and the maximum of ``values`` (milliseconds, rounded to a microsecond)."""
    ordered = sorted(values) or [0.0]

    def rank(q: float) -> float:
        return round(ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))], 3)

    return {"p50": rank(0.5), "p95": rank(0.95), "max": round(ordered[-1], 3)}


def single_threaded_executor() -> ThreadPoolExecutor:
    """One worker thread whose torch ops use one intra-op thread; the rest of the process keeps its setting.

    A single game's forward pass gains nothing from two OpenMP threads, and when the other core is busy (an
    evaluation, another process) waiting for the second thread costs tens of milliseconds a tick. torch's thread
    count is read once per thread (its lazy init), so the worker fixes its own and the setting is put back here.
    """
    previous = torch.get_num_threads()

    def one_thread() -> None:
        torch.get_num_threads()  # this thread's lazy init, before the setting below changes the process default
        torch.set_num_threads(1)

    executor = ThreadPoolExecutor(1, thread_name_prefix="batlab-play", initializer=one_thread)
    executor.submit(lambda: None).result()
    torch.set_num_threads(previous)
    return executor


@dataclass(frozen=True)
class PlaySpec:
    """A start message, checked: who plays, where, how long and how fast."""

    agent: str
    partner: str | None
    units: list[dict[str, Any]]
    human_index: int
    steps: int
    tick_hz: float
    queue: int
    seed: int
    layout: str = ""
    workspace: str = ""
    """The player's workspace (id and owner's key): its 3D kitchen shows the game live."""
    workspace_key: str = ""

    @property
    def stored_pair(self) -> tuple[str, str]:
        """(agent, partner) of the stored trajectory: chef 0 and chef 1, the person named ``HUMAN``."""
        return (HUMAN, self.agent) if self.human_index == 0 else (self.agent, HUMAN)


def _integer(message: dict[str, Any], name: str, default: int, low: int, high: int) -> int:
    value = message.get(name, default)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise Refused(f"{name} must be an integer from {low} to {high}, got {value!r}")
    return value


def _tick_hz(message: dict[str, Any]) -> float:
    value = message.get("tick_hz", DEFAULT_TICK_HZ)
    low, high = TICK_HZ_BOUNDS
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise Refused(f"tick_hz must be a number of steps per second from {low:g} to {high:g}, got {value!r}")
    return float(value)


def parse_start(message: Any, *, max_steps: int) -> PlaySpec:
    """The ``PlaySpec`` of a start message (``Refused`` naming the first problem); agent and units are checked
    against the service by ``PlayManager.start``."""
    if not isinstance(message, dict):
        raise Refused(f"a start message is a JSON object, got {type(message).__name__}")
    unknown = sorted(set(message) - set(START_FIELDS))
    if unknown:
        raise Refused(f"unknown field(s) {', '.join(map(repr, unknown))} in start; known: {', '.join(START_FIELDS)}")
    agent, partner, layout = message.get("agent"), message.get("partner"), message.get("layout", "")
    if not isinstance(agent, str) or not agent:
        raise Refused("start needs an agent id, e.g. 'coordination_ring/sp-s0'")
    if partner is not None and not isinstance(partner, str):
        raise Refused(f"partner must be an agent id or null, got {partner!r}")
    if not isinstance(layout, str):
        raise Refused(f"layout must be a layout name, got {layout!r}")
    workspace, workspace_key = message.get("workspace", ""), message.get("workspace_key", "")
    if not all(isinstance(v, str) and len(v) <= 64 for v in (workspace, workspace_key)):
        raise Refused("workspace and workspace_key must be the workspace's id and key (strings)")
    units = message.get("units") or []
    if not isinstance(units, list):
        raise Refused(f"units must be a JSON list of unit objects, got {type(units).__name__}")
    return PlaySpec(agent=agent, partner=partner or None, units=units,
                    human_index=_integer(message, "human_index", 0, 0, 1),
                    steps=_integer(message, "steps", min(DEFAULT_STEPS, max_steps), 1, max_steps),
                    tick_hz=_tick_hz(message), queue=_integer(message, "queue", DEFAULT_QUEUE, 1, MAX_QUEUE),
                    seed=_integer(message, "seed", 0, 0, 2**31 - 1), layout=layout, workspace=workspace,
                    workspace_key=workspace_key)


@dataclass
class PlaySession:
    """One game being played: the engine, the FIFO of key presses, the frame listeners."""

    id: int
    spec: PlaySpec
    game: HumanGame
    dropped: int = 0
    """Key presses refused because the queue was full."""
    _queue: deque[int] = field(default_factory=deque)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _listeners: list[Listener] = field(default_factory=list)

    @property
    def info(self) -> dict[str, Any]:
        """What is played: agent, kitchen, units, the person's chef, steps and tick rate."""
        spec = self.spec
        return {"id": self.id, "agent": spec.agent, "partner": spec.partner, "layout": spec.layout,
                "units": spec.units, "human_index": spec.human_index, "steps": spec.steps, "tick_hz": spec.tick_hz}

    @property
    def queued(self) -> int:
        with self._lock:
            return len(self._queue)

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener(frame)`` with the start frame and every tick's frame (from the tick's worker thread);
        returns the function that unsubscribes it. A listener that raises is logged and kept."""
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener) if listener in self._listeners else None

    def press(self, action: int | str) -> bool:
        """Queue a key press for the next free tick; False (and counted in ``dropped``) when the queue is full."""
        code = human_action(action)
        with self._lock:
            if len(self._queue) >= self.spec.queue:
                self.dropped += 1
                return False
            self._queue.append(code)
            return True

    def start_frame(self) -> Frame:
        return self._announce(self.game.frame(), None)

    def tick(self) -> Frame:
        """Play one step with the oldest queued press (or stay) and tell the listeners."""
        with self._lock:
            action = self._queue.popleft() if self._queue else int(Action.STAY)
        frame = self.game.step(action)
        return self._announce(frame, action)

    def _announce(self, frame: Frame, action: int | None) -> Frame:
        message = {"type": "frame", **frame, "human_index": self.spec.human_index, "queued": self.queued,
                   "dropped": self.dropped, "human_action": None if action is None else ACTION_NAMES[action],
                   "agent_ms": round(self.game.agent_ms[-1], 3) if self.game.agent_ms else None}
        for listener in list(self._listeners):
            try:
                listener(message)
            except Exception:  # a broken viewer must not stop the game
                LOG.exception("a play listener failed")
        return message

    async def run(self, send: Callable[[Frame], Awaitable[None]], *,
                  executor: ThreadPoolExecutor | None = None) -> None:
        """Send the start frame, then tick every ``1 / tick_hz`` s until the game is over, sending each frame. The
        first tick comes one period after the start frame (presses sent with the start are queued by then); a tick
        that runs late moves the schedule on rather than playing several ticks at once."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.spec.tick_hz
        await send(self.start_frame())
        deadline = loop.time() + period
        while not self.game.done:
            await asyncio.sleep(max(0.0, deadline - loop.time()))
            await send(await loop.run_in_executor(executor, self.tick))
            deadline = max(deadline + period, loop.time())


class PlayManager:
    """Starts play sessions (at most ``max_sessions`` at once), finishes them and compares them."""

    def __init__(self, service: AppService, *, max_sessions: int | None = None) -> None:
        self.service = service
        self.max_sessions = max_sessions or service.settings.max_play_sessions
        self.executor = single_threaded_executor()
        self._sessions: dict[int, PlaySession] = {}
        self._next_id = 1
        self._lock = threading.Lock()
        self._start_listeners: list[Callable[[PlaySession], None]] = []
        self._comparisons: dict[tuple, dict[str, Any]] = {}

    def active(self) -> list[PlaySession]:
        with self._lock:
            return list(self._sessions.values())

    def on_start(self, listener: Callable[[PlaySession], None]) -> None:
        """Call ``listener(session)`` whenever a game starts (before its first frame), e.g. to ``subscribe``."""
        self._start_listeners.append(listener)

    def start(self, message: Any) -> PlaySession:
        """A new session from a start message (``START_FIELDS``); ``Refused`` or ``NotFound`` naming the problem
        (unknown agent, a Python black box, bad units, steps over ``max_steps``, too many games at once)."""
        service = self.service
        spec = parse_start(message, max_steps=service.settings.max_steps)
        self._refuse_when_full()
        model, meta = service.model(spec.agent)
        layout_name = meta["layout"]
        if spec.layout and spec.layout != layout_name:
            raise Refused(f"agent {spec.agent} plays {layout_name!r}, not {spec.layout!r}")
        if spec.partner is not None:
            service.partner_model(spec.agent, spec.partner)
        parsed = service.check_units(layout_name, spec.units)
        units = [u.to_dict() for u in parsed]
        spec = replace(spec, units=units, layout=layout_name)
        game = HumanGame(load_layout(layout_name), service.start_state(layout_name, parsed), model,
                         human_index=spec.human_index, steps=spec.steps, seed=spec.seed)
        self.executor.submit(game.warm_up).result()  # in the thread that will tick it
        with self._lock:
            self._refuse_when_full(locked=True)
            session = PlaySession(self._next_id, spec, game)
            self._next_id += 1
            self._sessions[session.id] = session
        for listener in list(self._start_listeners):
            try:
                listener(session)
            except (ValueError, LookupError, PermissionError):  # the start message named a bad workspace
                self.release(session)
                raise
            except Exception:
                LOG.exception("a play start listener failed")
        return session

    def _refuse_when_full(self, *, locked: bool = False) -> None:
        count = len(self._sessions) if locked else len(self.active())
        if count >= self.max_sessions:
            raise Refused(f"{count} games are being played, the most this server allows at once "
                          f"(max_play_sessions); try again when one ends")

    def release(self, session: PlaySession) -> None:
        """The session is over (finished, stopped or disconnected): it no longer counts against the bound."""
        with self._lock:
            self._sessions.pop(session.id, None)

    def finish(self, session: PlaySession) -> dict[str, Any]:
        """Store a finished game as a trajectory and compare it: the ``done`` message (blocking: evaluations)."""
        game, spec = session.game, session.spec
        if not game.done:
            raise Refused(f"the game is not over: {game.t} of {game.steps} steps played")
        agent, partner = spec.stored_pair
        stored = self.service.store_game(agent=agent, partner=partner, layout=spec.layout, units=spec.units,
                                         seed=spec.seed, recording=game.recording)
        return {"type": "done", "trajectory_id": stored["id"], "score": game.score, "steps": game.steps,
                "human_index": spec.human_index, "dropped": session.dropped,
                "latency_ms": {"agent": percentiles(game.agent_ms), "tick": percentiles(game.tick_ms)},
                "comparison": self.comparison(spec, game.score)}

    def comparison(self, spec: PlaySpec, score: int) -> dict[str, Any]:
        """The person's score beside the agent + agent score (self-play, or with ``partner`` in cross-play) on the
        same kitchen and, for a perturbed one, on the clean kitchen too; ``games`` x ``steps`` games each,
        remembered per agent weights and kitchen."""
        kitchens = [("perturbed", spec.units)] if spec.units else []
        kitchens.append(("clean", []))
        agent_and_agent = {kitchen: self._agent_pair(spec, units) for kitchen, units in kitchens}
        return {"kitchen": kitchens[0][0], "you_and_agent": score, "agent_and_agent": agent_and_agent,
                "pairing": f"cross-play with {spec.partner}" if spec.partner else "self-play"}

    def _agent_pair(self, spec: PlaySpec, units: list[dict[str, Any]]) -> dict[str, Any]:
        service = self.service
        games = min(COMPARISON_GAMES, service.settings.max_games)
        weights = [service.agent(a).get("weights_sha256") for a in (spec.agent, spec.partner) if a is not None]
        key = (spec.agent, spec.partner, json.dumps(units, sort_keys=True), spec.steps, spec.seed, games, *weights)
        cached = self._comparisons.get(key)
        if cached is None:
            evaluation = service.evaluate(spec.agent, units=units, games=games, steps=spec.steps, seed=spec.seed,
                                          partner=spec.partner)
            cached = {name: evaluation[name] for name in ("mean", "se", "games", "steps", "id", "trajectory_id")}
            cached["evaluation_id"] = cached.pop("id")
            if len(self._comparisons) >= COMPARISON_CACHE:
                self._comparisons.pop(next(iter(self._comparisons)))
            self._comparisons[key] = cached
        return dict(cached)


_MANAGERS: weakref.WeakKeyDictionary[AppService, PlayManager] = weakref.WeakKeyDictionary()
_MANAGERS_LOCK = threading.Lock()


def play_manager(service: AppService) -> PlayManager:
    """The service's one ``PlayManager`` (made on first use; the WebSocket route and the scene share it)."""
    with _MANAGERS_LOCK:
        manager = _MANAGERS.get(service)
        if manager is None:
            manager = _MANAGERS[service] = PlayManager(service)
        return manager


__all__ = ["HUMAN", "PlayManager", "PlaySession", "PlaySpec", "parse_start", "percentiles", "play_manager"]
