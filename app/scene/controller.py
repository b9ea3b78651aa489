"""``KitchenScene``: what the browser can do to the shared workspace, as plain methods (the GUI callbacks only call
them, so everything can be driven and tested from Python), and ``start_scene``, which serves it with viser."""

from __future__ import annotations

import threading
from typing import Any

import viser

from app.scene import panels, playback
from app.scene.kitchen import KitchenView, build_kitchen, place_camera
from app.scene.state import Unit, Workspace, clicked_units, heat_values, preferred_agent, strongest_state
from app.scene.style import HEAT_KINDS, MODES
from app.scene.wiring import wire_panels
from app.service import AppService, NotFound
from core.errors import Refused
from core.sim.layout import Cell, Layout
from core.sim.layouts import PAPER_LAYOUTS, layout_names
from core.sim.perturb import units_from_json
from core.sim.render import frame_json


class KitchenScene:
    """The shared workspace (``state``), its kitchen in 3D (``view``) and its GUI panel (``gui``)."""

    def __init__(self, server: viser.ViserServer, service: AppService, *, layout: str = "coordination_ring"):
        self.server, self.service = server, service
        self.lock = threading.RLock()
        self.gui: panels.Panels = panels.build_panels(server.gui, layouts=self.layout_choices(), layout=layout,
                                                      limits=service.settings)
        self.state = Workspace(*self._fresh_kitchen(layout))
        self._show_kitchen()
        wire_panels(self)
        self._stop = playback.start(self)
        service.on_catalogue_change(self.refresh)  # an uploaded agent or a new kitchen joins the dropdowns at once

    @staticmethod
    def layout_choices() -> list[str]:
        """The paper's layouts first, then the other built-ins and the user's kitchens (imported or drawn)."""
        return [*PAPER_LAYOUTS, *(name for name in layout_names() if name not in PAPER_LAYOUTS)]

    # ------------------------------------------------------------------ the kitchen, its agent and partner

    def agents_for_layout(self, name: str | None = None) -> list[str]:
        """The agents that play layout ``name`` (default: the workspace's) with themselves."""
        name = name or self.state.layout_name
        return [a["id"] for a in self.service.agents(layout=name) if not a["partner_checkpoint"]]

    def partners_for_layout(self) -> list[str]:
        """The agents that can be a partner in cross-play: the layout's policy networks (not the scripted pair)."""
        return [a for a in self.agents_for_layout() if self.service.scripted_layout(a) is None]

    def set_layout(self, name: str) -> None:
        """A fresh, empty workspace on layout ``name``, its kitchen drawn anew and its preferred agent chosen."""
        with self.lock:
            self.state.change_layout(*self._fresh_kitchen(name))
            self.view.remove()
            self._show_kitchen()

    def _fresh_kitchen(self, name: str) -> tuple[Layout, int, str | None]:
        """Layout ``name`` (NotFound before anything is stored), a new empty workspace scenario on it, and the agent
        it starts with."""
        layout = self.service.layout(name)
        scenario_id = self.service.create_scenario(name, [], name="workspace")["id"]
        return layout, scenario_id, preferred_agent(self.agents_for_layout(name))

    def _show_kitchen(self) -> None:
        """Build the workspace's kitchen in 3D, put the camera on it, and show the workspace in it and the panels."""
        self.view: KitchenView = build_kitchen(self.server.scene, self.state.layout, self.on_cell_click)
        place_camera(self.server, self.state.layout)
        self.redraw()
        self.refresh()

    def set_agent(self, agent_id: str) -> None:
        with self.lock:
            _, meta = self.service.model(agent_id)
            if meta["layout"] != self.state.layout_name:
                raise Refused(f"agent {agent_id} plays {meta['layout']!r}, not {self.state.layout_name!r}")
            self.state.agent_id, self.state.attack, self.state.comparison = agent_id, None, {}
            self.redraw()
            self.refresh()

    def set_partner(self, partner_id: str | None) -> None:
        """Compare in cross-play with ``partner_id`` (None: self-play); checked against the current agent."""
        with self.lock:
            if partner_id is not None:
                self.service.partner_model(self._agent(), partner_id)
            self.state.partner_id, self.state.comparison = partner_id, {}
            self.refresh()

    def _agent(self) -> str:
        if self.state.agent_id is None:
            raise Refused(f"no agent is shipped for {self.state.layout_name!r}")
        return self.state.agent_id

    # ------------------------------------------------------------------ placing objects

    @property
    def units(self) -> list[Unit]:
        return self.service.scenario(self.state.scenario_id)["units"]

    def set_units(self, units: list[Unit]) -> bool:
        """Store new units for the workspace; a refused change keeps the old ones and shows why."""
        with self.lock:
            try:
                self.service.update_scenario(self.state.scenario_id, units)
            except ValueError as error:
                return self._refuse_quietly(f"refused: {error}")
            self.state.message = ""
            self.state.replay_frames = []
            self.redraw()
            self.refresh()
            return True

    def click_cell(self, x: int, y: int) -> bool:
        """What a click on cell (x, y) does in the current mode (place, swap, remove, fill a pot)."""
        with self.lock:
            try:
                units = clicked_units(self.units, self.state.mode, self.state.layout, (x, y))
            except ValueError as error:
                return self._refuse_quietly(str(error))
            return self.set_units(units)

    def on_cell_click(self, event: Any, cell: Cell) -> None:
        """A click in the browser on a counter, a pot or an object on one; a refusal is also a notification."""
        self.click_cell(*cell)
        if self.state.message and event.client is not None:
            event.client.add_notification("Placement refused", self.state.message, auto_close_seconds=4.0,
                                          color="red")

    def _refuse_quietly(self, message: str) -> bool:
        self.state.message = message
        self.refresh()
        return False

    def set_mode(self, mode: str) -> None:
        """What a click puts: one of ``MODES``."""
        if mode not in MODES:
            raise Refused(f"unknown click mode {mode!r}; choose from {list(MODES)}")
        self.state.mode = mode
        self.gui.kitchen.mode_label.content = f"Click mode: **{mode}**"

    def set_heat_kind(self, kind: str) -> None:
        """Colour counters and pots by J of units of ``kind`` (one of ``HEAT_KINDS``; "off": by terrain)."""
        if kind not in HEAT_KINDS:
            raise Refused(f"unknown overlay {kind!r}; choose from {list(HEAT_KINDS)}")
        with self.lock:
            self.state.heat_kind = kind
            self.view.paint_heat(heat_values(self.state.attack, kind))
            self.refresh()

    # ------------------------------------------------------------------ the attack and the comparison

    def compute_attack(self) -> dict[str, Any]:
        attack = self.service.attack(self._agent())
        with self.lock:
            self.state.attack = attack
            if self.state.heat_kind == "off":
                self.state.heat_kind = "onion"
            self.redraw()
            self.refresh()
        return attack

    def apply_attack_state(self, budget: int | None = None) -> list[Unit]:
        """Put the attack's strongest state (of ``budget`` units, default the full budget) in the workspace."""
        state = self._attack_state(self.state.attack or self.compute_attack(), budget)
        self.set_units(state)
        return state

    def _attack_state(self, attack: dict[str, Any], budget: int | None) -> list[Unit]:
        """The attack's strongest state of ``budget`` units; ValueError when it has none (not the clean start)."""
        budget = budget or attack["budget"]
        if budget != attack["budget"]:
            attack = self.service.attack(attack["agent"], budget=budget)
        return strongest_state(attack)

    def compare(self, *, games: int = 32, steps: int = 400) -> dict[str, dict[str, Any]]:
        """Evaluate the clean start, the user's state and the attack's state of the same size on the agent (in
        cross-play with the partner when one is chosen; the attack's state is always the agent's own)."""
        agent, partner = self._agent(), self.state.partner_id
        if partner is not None:
            self.service.partner_model(agent, partner)  # the agent may have changed since
        mine = self.units
        theirs = self._attack_state(self.state.attack or self.compute_attack(), max(len(mine), 1))
        results = {name: self.service.evaluate(agent, units=units, games=games, steps=steps, partner=partner)
                   for name, units in (("clean", []), ("yours", mine), ("attack", theirs))}
        self.state.comparison = results
        self.load_replay(results["yours"]["trajectory_id"])
        return results

    # ------------------------------------------------------------------ replay

    def load_replay(self, trajectory_id: int) -> None:
        frames = self.service.frames(trajectory_id)
        with self.lock:
            self.state.replay_frames, self.state.replay_t, self.state.playing = frames, 0, False
            self.show_frame(0)
            self.refresh()

    def show_frame(self, t: int) -> None:
        """Show the replay at timestep ``t`` (clamped to the replay), updating the kitchen's nodes in place."""
        with self.lock:
            frames = self.state.replay_frames
            if not frames:
                return
            self.state.replay_t = max(0, min(t, len(frames) - 1))
            self.view.show_frame(frames[self.state.replay_t])
            panels.show_time(self.gui.replay, self.state)

    def toggle_play(self) -> None:
        """Play from where the replay is (from the start when it is at its end), or pause it."""
        with self.lock:
            state = self.state
            if not state.replay_frames:
                raise Refused("nothing to replay yet: run a comparison first")
            if state.replay_t >= len(state.replay_frames) - 1:
                state.replay_t = 0
            state.playing = not state.playing

    def advance_replay(self) -> None:
        """One tick of playback: the next frame, or stop at the last one."""
        with self.lock:
            state = self.state
            if not (state.playing and state.replay_frames):
                return
            if state.replay_t >= len(state.replay_frames) - 1:
                state.playing = False
                self.refresh()
            else:
                self.show_frame(state.replay_t + 1)

    # ------------------------------------------------------------------ BAT jobs and the gallery

    def start_bat_job(self, *, steps: int = 1_000_000, **extra: Any) -> dict[str, Any]:
        agent = self._agent()
        if self.service.jobs is None:
            raise Refused("this server runs no job manager")
        job = self.service.jobs.create({"method": "bat", "agent": agent, "steps": steps, **extra})
        self.state.job_id = job["id"]
        self.refresh()
        return job

    def current_job(self) -> dict[str, Any] | None:
        """The workspace's BAT job as the job manager has it now, or None."""
        if self.state.job_id is None or self.service.jobs is None:
            return None
        try:
            return self.service.jobs.get(self.state.job_id)
        except NotFound:
            return None

    def show_job(self, job: dict[str, Any]) -> None:
        panels.show_job(self.gui.bat, job)
        if job["status"] == "done":
            self.refresh()  # its agent joins the dropdown

    def before_after(self, *, games: int = 32, steps: int = 400) -> dict[str, dict[str, Any]]:
        """The finished job's agent and its parent on the workspace scenario."""
        job = self.current_job()
        if job is None or job["status"] != "done":
            raise Refused("no finished BAT job to compare yet")
        parent, child = job["spec"]["agent"], job["result_agent"]
        results = {name: self.service.evaluate(agent, scenario_id=self.state.scenario_id, games=games, steps=steps)
                   for name, agent in (("before", parent), ("after", child))}
        panels.show_before_after(self.gui.bat, parent, child, results)
        return results

    def save_scenario(self, name: str) -> dict[str, Any]:
        saved = self.service.create_scenario(self.state.layout_name, self.units, name=name or "untitled")
        self.refresh()
        return saved

    def load_scenario(self, scenario_id: int) -> None:
        scenario = self.service.scenario(scenario_id)
        if scenario["layout"] != self.state.layout_name:
            self.set_layout(scenario["layout"])
        self.set_units(scenario["units"])

    # ------------------------------------------------------------------ drawing

    def redraw(self) -> None:
        """The workspace's start state in the kitchen, with the heatmap overlay when on."""
        with self.lock:
            layout = self.state.layout
            start = self.service.start_state(layout.name, units_from_json(self.units))
            self.view.show_frame(frame_json(layout, start))
            self.view.paint_heat(heat_values(self.state.attack, self.state.heat_kind))

    def refresh(self) -> None:
        """Every panel from the workspace: choices, status line, heatmap, comparison bars, replay slider."""
        with self.lock:
            state = self.state
            saved = [f"{s['id']}: {s['name']}" for s in self.service.scenarios(layout=state.layout_name)
                     if s["name"] != "workspace"]
            panels.show_choices(self.gui, state, layouts=self.layout_choices(), agents=self.agents_for_layout(),
                                partners=self.partners_for_layout(), saved=saved)
            panels.show_status(self.gui.status, state, self.units, self.service.settings.budget)
            panels.show_heatmap(self.gui.attack, state)
            panels.show_comparison(self.gui.compare, state.comparison)
            panels.show_time(self.gui.replay, state)

    def close(self) -> None:
        """Stop the background threads (playback, job watching)."""
        self._stop.set()


def start_scene(service: AppService, *, host: str, port: int) -> tuple[viser.ViserServer, KitchenScene]:
    """A viser server on ``host:port`` with the kitchen scene on ``service``."""
    server = viser.ViserServer(host=host, port=port, label="batlab", verbose=False)
    server.scene.set_up_direction("+z")
    return server, KitchenScene(server, service)
