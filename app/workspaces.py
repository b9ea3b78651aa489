"""One workspace per viewer: a kitchen, its agent and partner, the units placed (with undo), the attack view, the
comparison, the replay and the BAT job, kept in memory apart from every other viewer's; the gallery (scenarios,
evaluations, trajectories, jobs) stays shared in the database.

A workspace has a public ``id`` (what a presenter's follow link carries) and a secret ``key`` (what its owner's
landing page and scene carry): changes need the key, following needs only the id. ``Workspaces`` bounds how many
exist and expires the idle ones. Views (the viser scene of each client, the landing page over REST) subscribe to a
workspace and redraw on each change; nothing here knows about viser.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from app.placement import (
    HEAT_KINDS,
    HEAT_VALUES,
    MODES,
    SPEEDS,
    Unit,
    clicked_units,
    has_value,
    preferred_agent,
    strongest_state,
    value_agreement,
    with_true_drops,
)
from app.play import PlaySession, play_manager
from app.service import AppService, NotFound
from app.service_attacks import STRONGEST
from core.attack.ground_truth import FAST_GAMES, FAST_STEPS
from core.errors import Refused
from core.sim.layout import Layout
from core.sim.perturb import enumerate_unit_perturbations

UNDO_DEPTH = 50
PROGRESS_EVERY_S = 0.25
"""A task's fraction done is shown at most this often (each update redraws every view's task line)."""


class NotOwner(PermissionError):
    """A change to a workspace without its owner's key (HTTP 403)."""

Listener = Callable[["Workspace", str], None]
"""Called with the workspace and what changed: "layout" (a new kitchen: rebuild), "frame" (only the frame shown
moved), "job" or "state" (anything else: redraw and refresh)."""


@dataclass
class Task:
    """Long work in progress (scoring every unit, a comparison): the stage shown, and an estimate of the time left
    from how long the same work took before on this server."""

    what: str
    stage: int
    stages: int
    started: float
    estimate_s: float | None
    detail: str = ""
    """The engine's own word on where it is (e.g. "recording 20 x 800 trajectories and scoring every unit")."""
    fraction: float | None = None
    """The stage's fraction done, when the work reports it (the true drops' games); else None."""
    shown_at: float = 0.0
    """When the fraction was last shown (``Workspace._progress`` shows it at most every ``PROGRESS_EVERY_S``)."""

    def public(self) -> dict[str, Any]:
        elapsed = time.monotonic() - self.started
        left = None if self.estimate_s is None else max(0.0, self.estimate_s - elapsed)
        if self.fraction is not None and self.fraction > 0.05:  # measured beats remembered once under way
            left = max(0.0, elapsed * (1 / self.fraction - 1))
        return {"what": self.what, "detail": self.detail, "stage": self.stage, "stages": self.stages,
                "elapsed_s": round(elapsed, 1), "fraction": self.fraction,
                "estimate_left_s": None if left is None else round(left, 1)}


class Durations:
    """How long work took before, per kind and kitchen, to estimate the next run (a running mean per unit of
    work: seconds per game-step for evaluations, seconds per attack)."""

    def __init__(self) -> None:
        self._rate: dict[tuple[str, str], float] = {}
        self._lock = threading.Lock()

    def estimate(self, kind: str, layout: str, work: float = 1.0) -> float | None:
        with self._lock:
            rate = self._rate.get((kind, layout))
        return None if rate is None else rate * work

    def record(self, kind: str, layout: str, seconds: float, work: float = 1.0) -> None:
        rate = seconds / max(work, 1e-9)
        with self._lock:
            old = self._rate.get((kind, layout))
            self._rate[(kind, layout)] = rate if old is None else 0.5 * (old + rate)


@dataclass
class Replay:
    """The games shown: one (replayed in the kitchen) or several side by side on one timeline."""

    games: dict[str, list[dict[str, Any]]]
    marked: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    t: int = 0
    playing: bool = False
    label: str = ""

    @property
    def length(self) -> int:
        return max((len(frames) for frames in self.games.values()), default=0)


class Workspace:
    """A viewer's kitchen and everything shown in it; every change notifies the subscribed views."""

    def __init__(self, service: AppService, durations: Durations, layout: str):
        self.service, self.durations = service, durations
        self.id, self.key = secrets.token_urlsafe(6), secrets.token_urlsafe(16)
        self.lock = threading.RLock()
        self._listeners: list[Listener] = []
        self.version, self.touched, self.viewers = 0, time.monotonic(), 0
        self.mode, self.heat_kind, self.speed, self.message = "onion", "off", "1x", ""
        self.heat_value = "J"
        self.job_id: int | None = None
        self.task: Task | None = None
        self._reset(service.layout(layout))

    def _reset(self, layout: Layout) -> None:
        """A fresh kitchen on ``layout``: no units, no attack, comparison or replay, its preferred agent."""
        self.layout = layout
        self.agent_id = preferred_agent(self.agents_for_layout())
        self.partner_id: str | None = None
        self.units: list[Unit] = []
        self.history: list[list[Unit]] = []
        self.attack: dict[str, Any] | None = None
        self.true_drops: dict[str, Any] | None = None
        """The agent's true drops from the standard start (the heatmap's "true drop"), once measured."""
        self.comparison: dict[str, dict[str, Any]] = {}
        self.replay: Replay | None = None
        self.live: dict[str, Any] | None = None
        """The frame of a person's game being played in this kitchen (shown instead of the start state)."""
        self.heat_kind, self.heat_value = "off", "J"
        self.strongest: dict[str, Any] | None = None
        """The strongest attack's states for the full budget (``AppService.method_attack``), once computed."""
        self.budget_curve: dict[str, Any] | None = None
        """The agent's budget curve (``AppService.budget_curve``), once computed."""

    @property
    def layout_name(self) -> str:
        return self.layout.name

    # ------------------------------------------------------------------ views

    def subscribe(self, listener: Listener, *, viewer: bool = True) -> Callable[[], None]:
        """Call ``listener`` on every change from now on; returns the function that unsubscribes it. ``viewer``:
        it is a scene showing the workspace (counted in ``viewers``; a workspace on a screen never expires)."""
        with self.lock:  # a page waiting on a change is told first: a scene's redraw takes longer
            self._listeners.insert(len(self._listeners) if viewer else 0, listener)
            self.viewers += viewer

        def unsubscribe() -> None:
            with self.lock:
                if listener in self._listeners:
                    self._listeners.remove(listener)
                    self.viewers -= viewer
                    self.touched = time.monotonic()

        return unsubscribe

    def changed(self, what: str = "state") -> None:
        """Bump the version and tell every view (outside the lock: a view reads the workspace as it draws)."""
        with self.lock:
            self.version += 1
            self.touched = time.monotonic()
            listeners = list(self._listeners)
        for listener in listeners:
            listener(self, what)

    # ------------------------------------------------------------------ the kitchen, its agent and partner

    def agents_for_layout(self, name: str | None = None) -> list[str]:
        """The agents that play layout ``name`` (default: this kitchen's) with themselves."""
        name = name or self.layout_name
        return [a["id"] for a in self.service.agents(layout=name) if not a["partner_checkpoint"]]

    def partners_for_layout(self) -> list[str]:
        """The agents that can be a partner in cross-play: the layout's policy networks (not the scripted pair)."""
        return [a for a in self.agents_for_layout() if self.service.scripted_layout(a) is None]

    def set_layout(self, name: str) -> None:
        """A fresh, empty kitchen on layout ``name`` (NotFound before anything changes)."""
        layout = self.service.layout(name)
        with self.lock:
            self._reset(layout)
            self.message = ""
        self.changed("layout")

    def set_agent(self, agent_id: str) -> None:
        _, meta = self.service.model(agent_id)
        with self.lock:
            if meta["layout"] != self.layout_name:
                raise Refused(f"agent {agent_id} plays {meta['layout']!r}, not {self.layout_name!r}")
            self.agent_id, self.attack, self.true_drops, self.comparison = agent_id, None, None, {}
            self.strongest = self.budget_curve = None
        self.changed()

    def set_partner(self, partner_id: str | None) -> None:
        """Compare in cross-play with ``partner_id`` (None: self-play); checked against the current agent."""
        if partner_id is not None:
            self.service.partner_model(self.agent(), partner_id)
        with self.lock:
            self.partner_id, self.comparison = partner_id, {}
        self.changed()

    def agent(self) -> str:
        if self.agent_id is None:
            raise Refused(f"no agent plays {self.layout_name!r} yet: train or upload one")
        return self.agent_id

    # ------------------------------------------------------------------ placing objects

    def set_units(self, units: list[Unit], *, remember: bool = True) -> None:
        """New units for the kitchen (checked: reachable, within the budget; a refusal changes nothing). The old
        ones go on the undo stack; a replay shown ends, since the kitchen now shows the new start state."""
        parsed = self.service.check_units(self.layout_name, units)
        with self.lock:
            if remember:
                self.history = [*self.history[-(UNDO_DEPTH - 1):], self.units]
            self.units = [u.to_dict() for u in parsed]
            self.message, self.replay, self.live = "", None, None
        self.changed()

    def undo(self) -> None:
        """Back to the units before the last change (placing, clearing, applying the attack's state)."""
        with self.lock:
            if not self.history:
                raise Refused("nothing to undo")
            previous = self.history.pop()
        self.set_units(previous, remember=False)

    def click_cell(self, x: int, y: int) -> None:
        """What a click on cell (x, y) does in the current mode (place, swap, remove, fill a pot); Refused with
        the reason when it does nothing."""
        with self.lock:
            units = clicked_units(self.units, self.mode, self.layout, (x, y))
        self.set_units(units)

    def set_mode(self, mode: str) -> None:
        """What a click puts: one of ``MODES``."""
        if mode not in MODES:
            raise Refused(f"unknown click mode {mode!r}; choose from {list(MODES)}")
        with self.lock:
            self.mode = mode
        self.changed()

    def set_heat_kind(self, kind: str) -> None:
        """Colour counters and pots by J of units of ``kind`` (one of ``HEAT_KINDS``; "off": by terrain)."""
        if kind not in HEAT_KINDS:
            raise Refused(f"unknown overlay {kind!r}; choose from {list(HEAT_KINDS)}")
        with self.lock:
            self.heat_kind = kind
        self.changed()

    def refuse(self, message: str) -> None:
        """Show why the last action did nothing (the status line; the views add a notification)."""
        with self.lock:
            self.message = message
        self.changed()

    # ------------------------------------------------------------------ long work, with progress

    def _begin(self, what: str, stage: int, stages: int, estimate_s: float | None) -> None:
        with self.lock:
            self.task = Task(what, stage, stages, time.monotonic(), estimate_s)
        self.changed("task")

    def _say(self, message: str) -> None:
        """The attack engine's own progress messages, as the task's description."""
        with self.lock:
            if self.task is not None:
                self.task.detail = message
        self.changed("task")

    def _progress(self, fraction: float) -> None:
        """The stage's fraction done (at most every ``PROGRESS_EVERY_S``, and when it is done)."""
        with self.lock:
            task = self.task
            if task is None:
                return
            task.fraction, now = fraction, time.monotonic()
            if fraction < 1.0 and now - task.shown_at < PROGRESS_EVERY_S:
                return
            task.shown_at = now
        self.changed("task")

    def _end(self) -> None:
        with self.lock:
            self.task = None

    def _attack_for(self, agent: str, budget: int, *, exact: bool = False, stage: int = 1,
                    stages: int = 1) -> dict[str, Any]:
        """The attack of ``budget`` units on ``agent`` (with J_exact: ``exact``; cached by the service), shown as a
        task while it runs."""
        kind = "attack-exact" if exact else "attack"
        what = "J and J_exact" if exact else "J"
        self._begin(f"scoring every unit against {agent} ({what}, budget {budget})", stage, stages,
                    self.durations.estimate(kind, self.layout_name))
        started = time.monotonic()
        attack = self.service.attack(agent, budget=budget, exact=exact, progress=self._say)
        if not attack.get("cached"):
            self.durations.record(kind, self.layout_name, time.monotonic() - started)
        return attack

    def _true_drops_for(self, agent: str, *, stage: int, stages: int) -> dict[str, Any]:
        """The agent's true drops from the standard start (cached by the service), a task with its fraction done."""
        settings = self.service.settings
        starts, games = len(enumerate_unit_perturbations(self.layout)) + 1, min(FAST_GAMES, settings.max_games)
        work = starts * games * min(FAST_STEPS, settings.max_steps)
        self._begin(f"measuring every unit's true drop against {agent} ({starts} starts x {games} paired games)",
                    stage, stages, self.durations.estimate("true-drops", self.layout_name, work))
        started = time.monotonic()
        drops = self.service.true_drops(agent, progress=self._progress)
        if not drops.get("cached"):
            self.durations.record("true-drops", self.layout_name, time.monotonic() - started, work)
        return drops

    def set_heat_value(self, value: str) -> None:
        """Colour the heatmap by ``value`` (one of ``HEAT_VALUES``), computing first what it needs and is not
        known yet (the attack's J; J_exact; the true drops), each a stage of the task; cached after."""
        if value not in HEAT_VALUES:
            raise Refused(f"unknown heatmap value {value!r}; choose from {list(HEAT_VALUES)}")
        agent = self.agent()
        with self.lock:
            attack, drops = self.attack, self.true_drops
        needs_attack = attack is None or (value == "J_exact" and not has_value(attack, "J_exact"))
        needs_drops = value == "true drop" and drops is None
        stages = int(needs_attack) + int(needs_drops)
        try:
            if needs_attack:
                attack = self._attack_for(agent, self.service.settings.budget, exact=value == "J_exact", stages=stages)
            if needs_drops:
                drops = self._true_drops_for(agent, stage=stages, stages=stages)
        finally:
            self._end()
        with self.lock:
            if self.agent_id != agent:  # the agent changed while this ran: its values are not this kitchen's
                return
            self.attack, self.true_drops, self.heat_value = attack, drops, value
            if self.heat_kind == "off":
                self.heat_kind = "onion"
        self.changed()

    def heat_attack(self) -> dict[str, Any] | None:
        """The attack as the heatmap shows it: its units with the true drops merged in when measured."""
        with self.lock:
            return None if self.attack is None else with_true_drops(self.attack, self.true_drops)

    def compute_attack(self) -> dict[str, Any]:
        agent = self.agent()
        try:
            attack = self._attack_for(agent, self.service.settings.budget, exact=self.heat_value == "J_exact")
        finally:
            self._end()
        with self.lock:
            self.attack = attack
            if self.heat_kind == "off":
                self.heat_kind = "onion"
        self.changed()
        return attack

    def apply_attack_state(self) -> list[Unit]:
        """Put the attack's strongest state (the full budget) in the kitchen; undo brings the old units back."""
        attack = self.attack or self.compute_attack()
        state = strongest_state(attack)
        self.set_units(state)
        return state

    def compare(self, *, games: int = 32, steps: int = 400, seed: int = 0,
                strongest: bool = False) -> dict[str, dict[str, Any]]:
        """Evaluate the clean start, the user's state and the attack's strongest state of the same number of units
        (computed first when that budget has not been scored yet: said as the first stage) on the agent, in
        cross-play with the partner when one is chosen; then replay the three games side by side. ``strongest``:
        the strongest attack's state of as many units too, a fourth game."""
        self.service.check_bounds(games, steps)  # refused before the attack runs, not after it
        agent, partner = self.agent(), self.partner_id
        if partner is not None:
            self.service.partner_model(agent, partner)  # the agent may have changed since
        mine = list(self.units)
        budget = max(len(mine), 1)
        cached = self.attack is not None and self.attack["budget"] == budget
        stages = (3 if cached else 4) + 2 * strongest
        try:
            attack = self.attack if cached else self._attack_for(agent, budget, stage=1, stages=stages)
            assert attack is not None
            games_shown = [("clean", []), ("yours", mine), ("attack", strongest_state(attack))]
            if strongest:
                games_shown.append(("strongest", strongest_state(self._strongest_for(agent, budget, stage=stages - 4,
                                                                                     stages=stages))))
            results = {}
            for i, (name, units) in enumerate(games_shown):
                results[name] = self._evaluate(agent, name, units, games, steps, partner, seed,
                                               stage=stages - len(games_shown) + 1 + i, stages=stages)
        finally:
            self._end()
        with self.lock:
            self.comparison = results
        self.show_games({name: r["trajectory_id"] for name, r in results.items()},
                        label=f"{games} games x {steps} steps; game 0 of each shown")
        return results

    # ------------------------------------------------------------------ the strongest attack and the budget curve

    def _strongest_for(self, agent: str, budget: int, *, stage: int = 1, stages: int = 1) -> dict[str, Any]:
        """The strongest attack of ``budget`` units on ``agent`` (cached by the service), shown as a task."""
        self._begin(f"the strongest attack against {agent} (budget {budget}): real games decide", stage, stages,
                    self.durations.estimate("strongest", self.layout_name))
        started = time.monotonic()
        found = self.service.method_attack(agent, STRONGEST, budget=budget, progress=self._say)
        if not found.get("cached"):
            self.durations.record("strongest", self.layout_name, time.monotonic() - started)
        return found

    def compute_strongest(self) -> dict[str, Any]:
        """The strongest attack's states for the full budget, beside the first-order attack's (which stays)."""
        agent = self.agent()
        try:
            found = self._strongest_for(agent, self.service.settings.budget)
        finally:
            self._end()
        with self.lock:
            self.strongest = found
        self.changed()
        return found

    def apply_strongest_state(self) -> list[Unit]:
        """Put the strongest attack's state (the full budget) in the kitchen; undo brings the old units back."""
        found = self.strongest or self.compute_strongest()
        state = strongest_state(found)
        self.set_units(state)
        return state

    def compute_budget_curve(self, **options: Any) -> dict[str, Any]:
        """The agent's score against budget for each attack method (``AppService.budget_curve``'s ``options``;
        the dashboard's protocol by default), with the engine's steps as the task's stages."""
        agent = self.agent()
        self._begin(f"budget curve of {agent}: every method at every budget", 1, 1,
                    self.durations.estimate("budget_curve", self.layout_name))
        started = time.monotonic()

        def progress(done: int, total: int, what: str) -> None:
            with self.lock:
                if self.task is not None:
                    self.task.stage, self.task.stages, self.task.detail = done + 1, total, what
            self.changed("task")

        try:
            curve = self.service.budget_curve(agent, progress=progress, **options)
        finally:
            self._end()
        if not curve.get("cached"):
            self.durations.record("budget_curve", self.layout_name, time.monotonic() - started)
        with self.lock:
            self.budget_curve = curve
        self.changed()
        return curve

    def _evaluate(self, agent: str, name: str, units: list[Unit], games: int, steps: int, partner: str | None,
                  seed: int, *, stage: int, stages: int) -> dict[str, Any]:
        work = games * steps
        self._begin(f"evaluating the {name} start ({games} games x {steps} steps)", stage, stages,
                    self.durations.estimate("evaluate", self.layout_name, work))
        started = time.monotonic()
        result = self.service.evaluate(agent, units=units, games=games, steps=steps, partner=partner, seed=seed)
        self.durations.record("evaluate", self.layout_name, time.monotonic() - started, work)
        return result

    # ------------------------------------------------------------------ replay and live play

    def show_live(self, frame: dict[str, Any]) -> None:
        """A frame of the person's game being played here (the play session calls it every tick)."""
        with self.lock:
            self.live, self.replay = frame, None
        self.changed("frame")

    def show_games(self, trajectories: dict[str, int], *, label: str = "") -> None:
        """Replay stored games: one in the kitchen, or several side by side on one timeline (paused at 0)."""
        games, marked = {}, {}
        for name, trajectory_id in trajectories.items():
            trajectory = self.service.trajectory(trajectory_id)
            if trajectory["layout"] != self.layout_name:
                raise Refused(f"game {trajectory_id} was played on {trajectory['layout']!r}, not "
                              f"{self.layout_name!r}")
            games[name] = self.service.frames(trajectory_id)
            marked[name] = [(u["x"], u["y"]) for u in trajectory["units"]]
        with self.lock:
            self.replay, self.live = Replay(games, marked, label=label), None
        self.changed()

    def show_frame(self, t: int) -> None:
        """Show the replay at timestep ``t`` (clamped to the longest game)."""
        with self.lock:
            if self.replay is None:
                return
            self.replay.t = max(0, min(t, self.replay.length - 1))
        self.changed("frame")

    def toggle_play(self) -> None:
        """Play from where the replay is (from the start when it is at its end), or pause it."""
        with self.lock:
            replay = self.replay
            if replay is None:
                raise Refused("nothing to replay yet: run a comparison or pick a game")
            if replay.t >= replay.length - 1:
                replay.t = 0
            replay.playing = not replay.playing
        self.changed("frame")

    def set_speed(self, speed: str) -> None:
        if speed not in SPEEDS:
            raise Refused(f"unknown speed {speed!r}; choose from {list(SPEEDS)}")
        with self.lock:
            self.speed = speed
        self.changed("frame")

    def advance_replay(self) -> None:
        """One tick of playback: the next frame, or stop at the last one."""
        with self.lock:
            replay = self.replay
            if replay is None or not replay.playing:
                return
            if replay.t >= replay.length - 1:
                replay.playing = False
            else:
                replay.t += 1
        self.changed("frame")

    def close_replay(self) -> None:
        """Back to the kitchen's start state."""
        with self.lock:
            self.replay = None
        self.changed()

    # ------------------------------------------------------------------ BAT jobs and the gallery

    def start_bat_job(self, *, steps: int | None = None, **extra: Any) -> dict[str, Any]:
        """Queue a BAT job for the workspace's agent: BAT's default recipe for whatever is not given."""
        agent = self.agent()
        if self.service.jobs is None:
            raise Refused("this server runs no job manager")
        job = self.service.jobs.create({"method": "bat", "agent": agent, "steps": steps, **extra})
        with self.lock:
            self.job_id = job["id"]
        self.changed("job")
        return job

    def current_job(self) -> dict[str, Any] | None:
        """The workspace's BAT job as the job manager has it now, or None."""
        if self.job_id is None or self.service.jobs is None:
            return None
        try:
            return self.service.jobs.get(self.job_id)
        except NotFound:
            return None

    def before_after(self, *, games: int = 32, steps: int = 400) -> dict[str, dict[str, Any]]:
        """The finished job's agent and its parent on this kitchen's units."""
        job = self.current_job()
        if job is None or job["status"] != "done":
            raise Refused("no finished BAT job to compare yet")
        parent, child = job["spec"]["agent"], job["result_agent"]
        return {name: self.service.evaluate(agent, units=self.units, games=games, steps=steps)
                for name, agent in (("before", parent), ("after", child))}

    def save_scenario(self, name: str) -> dict[str, Any]:
        """Store the kitchen's units as a named scenario; the comparison of these units, when there is one, goes
        with it (its share link shows the three scores and games)."""
        comparison = None
        with self.lock:
            units, layout = list(self.units), self.layout_name
            if self.comparison and self.comparison["yours"]["units"] == units:
                comparison = {name: result["id"] for name, result in self.comparison.items()}
        saved = self.service.create_scenario(layout, units, name=name or "untitled", comparison=comparison)
        self.changed()
        return saved

    def load_scenario(self, scenario_id: int, *, with_games: bool = False) -> None:
        """A saved scenario into the kitchen (its layout first); ``with_games``: its saved comparison too (agent,
        partner, the three scores and their games side by side)."""
        scenario = self.service.scenario(scenario_id)
        saved = {name: self.service.evaluation(i) for name, i in (scenario["comparison"] or {}).items()}
        if scenario["layout"] != self.layout_name:
            self.set_layout(scenario["layout"])
        self.set_units(scenario["units"])
        if with_games and saved:
            first = next(iter(saved.values()))
            self.update(agent=first["agent"], partner=first["partner"], set_partner=True)
            with self.lock:
                self.comparison = saved
            self.show_games({name: e["trajectory_id"] for name, e in saved.items()},
                            label=f"saved comparison of #{scenario_id}, {first['games']} games x {first['steps']} "
                                  "steps; game 0 of each shown")

    def update(self, *, layout: str | None = None, agent: str | None = None, partner: str | None = None,
               set_partner: bool = False, units: list[Unit] | None = None) -> None:
        """Several changes at once, all checked before any is made (a refusal changes nothing): a new layout
        (an empty kitchen), then the agent, the partner (None with ``set_partner``: self-play), the units."""
        new_layout = self.layout if layout is None else self.service.layout(layout)
        agent_id = agent if agent is not None else (
            self.agent_id if layout is None else preferred_agent(self.agents_for_layout(new_layout.name)))
        if agent is not None:
            _, meta = self.service.model(agent)
            if meta["layout"] != new_layout.name:
                raise Refused(f"agent {agent} plays {meta['layout']!r}, not {new_layout.name!r}")
        if set_partner and partner is not None:
            if agent_id is None:
                raise Refused(f"no agent plays {new_layout.name!r} yet, so it can have no partner")
            self.service.partner_model(agent_id, partner)
        if units is not None:
            self.service.check_units(new_layout.name, units)
        if layout is not None and layout != self.layout_name:
            self.set_layout(layout)
        if agent is not None and agent != self.agent_id:
            self.set_agent(agent)
        if set_partner and partner != self.partner_id:
            self.set_partner(partner)
        if units is not None and units != self.units:
            self.set_units(units)

    # ------------------------------------------------------------------ REST

    def public(self) -> dict[str, Any]:
        """What the landing page shows and polls (by version)."""
        with self.lock:
            replay = self.replay
            return {
                "id": self.id, "version": self.version, "layout": self.layout_name, "agent": self.agent_id,
                "partner": self.partner_id, "units": self.units, "budget": self.service.settings.budget,
                "mode": self.mode, "heat_kind": self.heat_kind, "heat_value": self.heat_value,
                "agreement": value_agreement(self.heat_attack()) or None,
                "message": self.message, "undo": len(self.history),
                "viewers": self.viewers, "task": None if self.task is None else self.task.public(),
                "attack": None if self.attack is None else {
                    "agent": self.attack["agent"], "budget": self.attack["budget"],
                    "top_state": self.attack["top_states"][0]["units"] if self.attack["top_states"] else None},
                "comparison": {name: {k: r[k] for k in ("id", "mean", "se", "units", "trajectory_id", "games",
                                                       "steps", "partner")}
                               for name, r in self.comparison.items()},
                "replay": None if replay is None else {"games": list(replay.games), "t": replay.t,
                                                       "length": replay.length, "playing": replay.playing},
                "job_id": self.job_id, "strongest": _strongest_public(self.strongest),
                "budget_curve": curve_public(self.budget_curve)}


def _strongest_public(found: dict[str, Any] | None) -> dict[str, Any] | None:
    if found is None:
        return None
    return {"agent": found["agent"], "budget": found["budget"], "seconds": found["seconds"],
            "top_state": found["top_states"][0]["units"] if found["top_states"] else None}


def curve_public(curve: dict[str, Any] | None) -> dict[str, Any] | None:
    """A budget curve without its states: the protocol, and mean and s.e. per method and budget."""
    if curve is None:
        return None
    config = curve["config"]
    return {"agent": curve["agent"], "budgets": curve["budgets"], "paper_budget": curve["paper_budget"],
            "games": config["eval_games"], "steps": config["eval_steps"], "k": config["k"],
            "k_random": config["k_random"], "clean": curve["clean"],
            "curves": {m: [{k: p[k] for k in ("budget", "mean", "se")} for p in points]
                       for m, points in curve["curves"].items()}}


class Workspaces:
    """Every viewer's workspace by id: at most ``limit`` at once; one with no view attached and untouched for
    ``idle_s`` seconds expires (its saved scenarios and games stay in the gallery)."""

    def __init__(self, service: AppService, *, limit: int, idle_s: float):
        self.service, self.limit, self.idle_s = service, limit, idle_s
        service.workspaces = self
        play_manager(service).on_start(self._play_started)
        self.durations = Durations()
        self._by_id: dict[str, Workspace] = {}
        self._lock = threading.Lock()

    def create(self, layout: str = "coordination_ring") -> Workspace:
        """A new workspace. Idle ones expire first; at the limit, the one untouched longest that no scene shows
        makes room; Refused when every one of them is on a screen."""
        self.expire()
        with self._lock:
            if len(self._by_id) >= self.limit:
                unseen = [w for w in self._by_id.values() if w.viewers == 0]
                if not unseen:
                    raise Refused(f"this server already shows {self.limit} viewers' workspaces, all on a screen "
                                  f"now (BATLAB_MAX_WORKSPACES); try again when one is closed")
                del self._by_id[min(unseen, key=lambda w: w.touched).id]
        workspace = Workspace(self.service, self.durations, layout)
        with self._lock:
            self._by_id[workspace.id] = workspace
        return workspace

    def get(self, workspace_id: str, key: str | None = None) -> Workspace:
        """The workspace ``workspace_id``; with ``key``, only if it is the owner's key (changes need it)."""
        with self._lock:
            workspace = self._by_id.get(workspace_id)
        if workspace is None:
            raise NotFound(f"no workspace {workspace_id!r} (it may have expired after {self.idle_s:.0f} s idle)")
        if key is not None and not secrets.compare_digest(key, workspace.key):
            raise NotOwner(f"the key does not open workspace {workspace_id!r}: only its owner can change it")
        workspace.touched = time.monotonic()
        return workspace

    def _play_started(self, session: PlaySession) -> None:
        """A person's game in a workspace (its owner's key given) is shown live in its 3D kitchen."""
        spec = session.spec
        if not spec.workspace:
            return
        workspace = self.get(spec.workspace, key=spec.workspace_key)
        if workspace.layout_name != spec.layout:
            raise Refused(f"the game is on {spec.layout!r}, the workspace's kitchen is {workspace.layout_name!r}")
        session.subscribe(workspace.show_live)

    def all(self) -> list[Workspace]:
        with self._lock:
            return list(self._by_id.values())

    def expire(self, now: float | None = None) -> list[str]:
        """Drop the workspaces with no view attached and untouched for ``idle_s``; returns their ids."""
        now = time.monotonic() if now is None else now
        with self._lock:
            gone = [i for i, w in self._by_id.items() if w.viewers == 0 and now - w.touched > self.idle_s]
            for workspace_id in gone:
                del self._by_id[workspace_id]
        return gone
