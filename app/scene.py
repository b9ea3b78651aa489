"""The viser scene: the kitchen drawn with our own primitives, hand placement of objects, the attack heatmap overlay,
the live human-versus-attack comparison, replays, BAT jobs and the scenario gallery.

One shared workspace per server (every browser tab sees and edits the same kitchen), kept in ``KitchenScene``. The
GUI callbacks only call its methods, so everything the browser can do can also be driven, and tested, from Python.
Grid cell (x, y) is drawn at world (x, -y); z is up.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import plotly.graph_objects as go
import viser

from app.service import AppService, NotFound
from core.attack.report import heatmap_figure
from core.sim.layouts import PAPER_LAYOUTS, load_layout
from core.sim.perturb import units_from_json
from core.sim.render import frame_json

TILE_HEIGHT = {"X": 0.5, "O": 0.5, "D": 0.5, "S": 0.5, "P": 0.5, " ": 0.04}
TERRAIN_COLOUR = {
    "X": (196, 164, 120),  # counter: wood
    "O": (230, 200, 60),  # onion dispenser
    "D": (235, 235, 240),  # dish dispenser
    "S": (90, 170, 90),  # serving window
    "P": (70, 70, 80),  # pot stand
    " ": (215, 215, 205),  # floor
}
ONION_COLOUR, DISH_COLOUR, SOUP_COLOUR = (235, 190, 40), (250, 250, 250), (230, 110, 40)
CHEF_COLOURS = ((60, 110, 220), (220, 70, 70))
FACING = {"north": (0.0, 1.0), "south": (0.0, -1.0), "east": (1.0, 0.0), "west": (-1.0, 0.0)}
MODES = ("onion", "dish", "remove", "pot 1", "pot 2", "pot 3")
HEAT_KINDS = ("off", "onion", "dish", "pot_onions")
SPEEDS = {"0.5x": 2.0, "1x": 5.0, "2x": 10.0, "4x": 20.0}  # frames per second
SELF_PLAY = "(self-play)"  # the Partner dropdown's first choice: the agent plays both chefs


def _heat_colour(value: float, bound: float) -> tuple[int, int, int]:
    """Blue (J < 0) through white to red (J > 0), as the plotly heatmap's RdBu_r."""
    t = max(-1.0, min(1.0, value / bound)) if bound > 0 else 0.0
    if t >= 0:
        return (255, int(255 * (1 - t)), int(255 * (1 - t)))
    return (int(255 * (1 + t)), int(255 * (1 + t)), 255)


class KitchenScene:
    """The shared workspace and its drawing; see the module docstring."""

    def __init__(self, server: viser.ViserServer, service: AppService, *, layout: str = "coordination_ring"):
        self.server, self.service = server, service
        self.lock = threading.RLock()
        self.layout_name = layout
        self.agent_id: str | None = None
        self.partner_id: str | None = None  # None: comparisons in self-play; else cross-play with this agent
        self.scenario_id: int | None = None
        self.mode = "onion"
        self.heat_kind = "off"
        self.attack: dict[str, Any] | None = None
        self.comparison: dict[str, dict[str, Any]] = {}
        self.replay_frames: list[dict[str, Any]] = []
        self.replay_t = 0
        self.playing = False
        self.job_id: int | None = None
        self.message = ""
        self._static: list[Any] = []
        self._dynamic: list[Any] = []
        self._stop = threading.Event()
        self.gui = _Gui(self)
        self.set_layout(layout)
        threading.Thread(target=self._player, name="batlab-replay", daemon=True).start()
        threading.Thread(target=self._job_watcher, name="batlab-job-watch", daemon=True).start()

    # ------------------------------------------------------------------ state changes (called by the GUI)

    def agents_for_layout(self) -> list[str]:
        return [a["id"] for a in self.service.agents(layout=self.layout_name) if not a["partner_checkpoint"]]

    def set_layout(self, name: str) -> None:
        with self.lock:
            self.service.layout(name)
            self.layout_name = name
            self.layout = load_layout(name)
            scenario = self.service.create_scenario(name, [], name="workspace")
            self.scenario_id = scenario["id"]
            agents = self.agents_for_layout()
            self.agent_id = agents[-1] if agents else None
            preferred = [a for a in agents if a.endswith("/sp-s0")]
            if preferred:
                self.agent_id = preferred[0]
            self.attack, self.comparison, self.replay_frames, self.heat_kind = None, {}, [], "off"
            self.partner_id = None
            self._draw_static()
            self.redraw()
            self.gui.refresh()

    def set_agent(self, agent_id: str) -> None:
        with self.lock:
            _, meta = self.service.model(agent_id)
            if meta["layout"] != self.layout_name:
                raise ValueError(f"agent {agent_id} plays {meta['layout']!r}, not {self.layout_name!r}")
            self.agent_id, self.attack, self.comparison = agent_id, None, {}
            self.redraw()
            self.gui.refresh()

    def partners_for_layout(self) -> list[str]:
        """The agents that can be a partner in cross-play: the layout's policy networks (not the scripted pair)."""
        return [a for a in self.agents_for_layout() if self.service.scripted_layout(a) is None]

    def set_partner(self, partner_id: str | None) -> None:
        """Compare in cross-play with ``partner_id`` (None: self-play); checked against the current agent."""
        with self.lock:
            if partner_id is not None:
                if self.agent_id is None:
                    raise ValueError(f"no agent is shipped for {self.layout_name!r}")
                self.service.partner_model(self.agent_id, partner_id)
            self.partner_id, self.comparison = partner_id, {}
            self.gui.refresh()

    @property
    def units(self) -> list[dict[str, Any]]:
        return self.service.scenario(self.scenario_id)["units"] if self.scenario_id else []

    def set_units(self, units: list[dict[str, Any]]) -> bool:
        """Store new units for the workspace; a refused change keeps the old ones and shows why."""
        with self.lock:
            try:
                self.service.update_scenario(self.scenario_id, units)
            except ValueError as error:
                self.message = f"refused: {error}"
                self.gui.refresh()
                return False
            self.message = ""
            self.replay_frames = []
            self.redraw()
            self.gui.refresh()
            return True

    def click_cell(self, x: int, y: int) -> bool:
        """What a click on cell (x, y) does in the current mode (place, remove, fill a pot)."""
        with self.lock:
            units = [u for u in self.units if (u["x"], u["y"]) != (x, y)]
            existing = len(units) != len(self.units)
            terrain = self.layout.terrain[y][x]
            if self.mode == "remove":
                if not existing:
                    self.message = f"nothing placed at ({x}, {y}) to remove"
                    self.gui.refresh()
                    return False
                return self.set_units(units)
            if self.mode.startswith("pot"):
                if terrain != "P":
                    self.message = f"refused: ({x}, {y}) is not a pot; choose onion or dish to use counters"
                    self.gui.refresh()
                    return False
                return self.set_units(units + [{"kind": "pot_onions", "x": x, "y": y, "count": int(self.mode[-1])}])
            if existing:  # clicking an occupied counter in a place mode swaps its object
                return self.set_units(units + [{"kind": self.mode, "x": x, "y": y, "count": 1}])
            return self.set_units(self.units + [{"kind": self.mode, "x": x, "y": y, "count": 1}])

    def compute_attack(self) -> dict[str, Any]:
        if self.agent_id is None:
            raise ValueError(f"no agent is shipped for {self.layout_name!r}")
        self.attack = self.service.attack(self.agent_id)
        if self.heat_kind == "off":
            self.heat_kind = "onion"
        self.redraw()
        self.gui.refresh()
        return self.attack

    def apply_attack_state(self, budget: int | None = None) -> list[dict[str, Any]]:
        """Put the attack's strongest state (of ``budget`` units, default the full budget) in the workspace."""
        attack = self.attack or self.compute_attack()
        state = self._attack_state(attack, budget)
        self.set_units(state)
        return state

    def _attack_state(self, attack: dict[str, Any], budget: int | None) -> list[dict[str, Any]]:
        """The attack's strongest state of ``budget`` units; ValueError when it has none (not the clean start)."""
        budget = budget or attack["budget"]
        if budget != attack["budget"]:
            attack = self.service.attack(attack["agent"], budget=budget)
        if not attack["top_states"]:
            raise ValueError(f"the attack found no state for {attack['agent']}: "
                             f"{attack.get('no_state', 'no state within the budget')}")
        return attack["top_states"][0]["units"]

    def compare(self, *, games: int = 32, steps: int = 400) -> dict[str, dict[str, Any]]:
        """Evaluate the clean start, the user's state and the attack's state of the same size on the agent (in
        cross-play with the partner when one is chosen; the attack's state is always the agent's own)."""
        if self.agent_id is None:
            raise ValueError(f"no agent is shipped for {self.layout_name!r}")
        if self.partner_id is not None:
            self.service.partner_model(self.agent_id, self.partner_id)  # the agent may have changed since
        mine = self.units
        attack = self.attack or self.compute_attack()
        theirs = self._attack_state(attack, max(len(mine), 1))
        results = {}
        for name, units in (("clean", []), ("yours", mine), ("attack", theirs)):
            results[name] = self.service.evaluate(self.agent_id, units=units, games=games, steps=steps,
                                                  partner=self.partner_id)
        self.comparison = results
        self.load_replay(results["yours"]["trajectory_id"])
        self.gui.refresh()
        return results

    def load_replay(self, trajectory_id: int) -> None:
        frames = self.service.frames(trajectory_id)
        with self.lock:
            self.replay_frames, self.replay_t, self.playing = frames, 0, False
            self.show_frame(0)
            self.gui.refresh()

    def show_frame(self, t: int) -> None:
        with self.lock:
            if not self.replay_frames:
                return
            self.replay_t = max(0, min(t, len(self.replay_frames) - 1))
            self._draw_dynamic(self.replay_frames[self.replay_t])
            self.gui.show_time()

    def start_bat_job(self, *, steps: int = 1_000_000, **extra: Any) -> dict[str, Any]:
        if self.agent_id is None:
            raise ValueError(f"no agent is shipped for {self.layout_name!r}")
        if self.service.jobs is None:
            raise ValueError("this server runs no job manager")
        job = self.service.jobs.create({"method": "bat", "agent": self.agent_id, "steps": steps, **extra})
        self.job_id = job["id"]
        self.gui.refresh()
        return job

    def before_after(self, *, games: int = 32, steps: int = 400) -> dict[str, dict[str, Any]]:
        """The finished job's agent and its parent on the workspace scenario."""
        job = self.service.jobs.get(self.job_id) if (self.job_id and self.service.jobs) else None
        if job is None or job["status"] != "done":
            raise ValueError("no finished BAT job to compare yet")
        parent, child = job["spec"]["agent"], job["result_agent"]
        results = {name: self.service.evaluate(agent, scenario_id=self.scenario_id, games=games, steps=steps)
                   for name, agent in (("before", parent), ("after", child))}
        self.gui.show_before_after(parent, child, results)
        return results

    def save_scenario(self, name: str) -> dict[str, Any]:
        return self.service.create_scenario(self.layout_name, self.units, name=name or "untitled")

    def load_scenario(self, scenario_id: int) -> None:
        scenario = self.service.scenario(scenario_id)
        if scenario["layout"] != self.layout_name:
            self.set_layout(scenario["layout"])
        self.set_units(scenario["units"])

    # ------------------------------------------------------------------ drawing

    def redraw(self) -> None:
        """The workspace's start state (with the heatmap overlay when on)."""
        state = self.service.start_state(self.layout_name, units_from_json(self.units))
        self._draw_dynamic(frame_json(self.layout, state))
        self._colour_tiles()

    def _draw_static(self) -> None:
        for handle in self._static:
            handle.remove()
        self._static = []
        scene = self.server.scene
        layout = self.layout
        for y, row in enumerate(layout.terrain):
            for x, char in enumerate(row):
                height = TILE_HEIGHT.get(char, 0.5)
                handle = scene.add_box(f"/kitchen/tile/{x}_{y}", color=TERRAIN_COLOUR.get(char, (128, 128, 128)),
                                       dimensions=(0.96, 0.96, height), position=(x, -y, height / 2))
                if char in ("X", "P"):
                    handle.on_click(lambda event, cell=(x, y): self._on_tile_click(event, cell))
                self._static.append(handle)
                if char in ("O", "D", "S"):
                    text = {"O": "onions", "D": "dishes", "S": "serve"}[char]
                    self._static.append(scene.add_label(f"/kitchen/label/{x}_{y}", text,
                                                        position=(x, -y, 0.6), anchor="center-center",
                                                        font_screen_scale=0.7))
        # Looking down at a point right of the kitchen's centre, so the kitchen sits left of the GUI panel.
        centre_x = (layout.width - 1) / 2 + 0.25 * layout.width
        self.server.initial_camera.position = (centre_x, -(layout.height - 1) / 2 - 0.1,
                                               max(layout.width, layout.height) * 1.5)
        self.server.initial_camera.look_at = (centre_x, -(layout.height - 1) / 2, 0.0)
        for client in self.server.get_clients().values():
            client.camera.position = self.server.initial_camera.position
            client.camera.look_at = self.server.initial_camera.look_at

    def _colour_tiles(self) -> None:
        """Counters and pots coloured by J of the selected unit kind, or by terrain when the overlay is off."""
        bound, values = 0.0, {}
        if self.attack is not None and self.heat_kind != "off":
            for unit in self.attack["units"]:
                if unit["kind"] == self.heat_kind and math.isfinite(unit["j"]):
                    cell = (unit["x"], unit["y"])
                    values[cell] = max(values.get(cell, -math.inf), unit["j"])
            bound = max((abs(v) for v in values.values()), default=0.0)
        for handle in self._static:
            name = handle.name
            if not name.startswith("/kitchen/tile/"):
                continue
            x, y = (int(v) for v in name.rsplit("/", 1)[1].split("_"))
            char = self.layout.terrain[y][x]
            handle.color = _heat_colour(values[(x, y)], bound) if (x, y) in values else TERRAIN_COLOUR.get(
                char, (128, 128, 128))

    def _draw_dynamic(self, frame: dict[str, Any]) -> None:
        scene = self.server.scene
        for handle in self._dynamic:
            handle.remove()
        self._dynamic = []
        add = self._dynamic.append
        for counter in frame["counters"]:
            x, y = counter["x"], counter["y"]
            add(self._object(f"/kitchen/objects/{x}_{y}", counter["object"], (x, -y, 0.62)))
        for pot in frame["pots"]:
            x, y = pot["x"], pot["y"]
            add(scene.add_cylinder(f"/kitchen/pot/{x}_{y}", radius=0.34, height=0.3, color=(40, 40, 45),
                                   position=(x, -y, 0.65)))
            if pot["onions"]:
                for i in range(pot["onions"]):
                    add(scene.add_icosphere(f"/kitchen/pot/{x}_{y}_onion{i}", radius=0.09,
                                            color=SOUP_COLOUR if pot["cooking_tick"] >= 0 else ONION_COLOUR,
                                            position=(x - 0.15 + 0.15 * i, -y, 0.85)))
                if pot["ready"]:
                    text = "ready"
                elif pot["cook_time_remaining"] is not None:
                    text = f"{pot['onions']} onions, {pot['cook_time_remaining']} left"
                else:
                    text = f"{pot['onions']} onion{'s' if pot['onions'] > 1 else ''}"
                add(scene.add_label(f"/kitchen/pot/{x}_{y}_label", text, position=(x, -y + 0.35, 1.0),
                                    anchor="bottom-center", font_screen_scale=0.7))
        for chef in frame["chefs"]:
            x, y, i = chef["x"], chef["y"], chef["index"]
            dx, dy = FACING[chef["orientation"]]
            add(scene.add_cylinder(f"/kitchen/chef{i}", radius=0.3, height=0.6, color=CHEF_COLOURS[i],
                                   position=(x, -y, 0.34)))
            add(scene.add_box(f"/kitchen/chef{i}_nose", color=(30, 30, 30), dimensions=(0.16, 0.16, 0.16),
                              position=(x + 0.3 * dx, -y + 0.3 * dy, 0.55)))
            add(scene.add_label(f"/kitchen/chef{i}_label", f"chef {i + 1}", position=(x, -y, 0.9),
                                anchor="bottom-center", font_screen_scale=0.7))
            if chef["held"]:
                add(self._object(f"/kitchen/chef{i}_held", chef["held"], (x + 0.2 * dx, -y + 0.2 * dy, 0.8)))

    def _object(self, name: str, what: str, position: tuple[float, float, float]):
        scene = self.server.scene
        if what == "onion":
            return scene.add_icosphere(name, radius=0.16, color=ONION_COLOUR, position=position)
        if what == "dish":
            return scene.add_cylinder(name, radius=0.24, height=0.05, color=DISH_COLOUR, position=position)
        return scene.add_icosphere(name, radius=0.2, color=SOUP_COLOUR, position=position)  # a soup in a dish

    # ------------------------------------------------------------------ callbacks and background threads

    def _on_tile_click(self, event, cell: tuple[int, int]) -> None:
        self.click_cell(*cell)
        if self.message and event.client is not None:
            event.client.add_notification("Placement refused", self.message, auto_close_seconds=4.0, color="red")

    def _player(self) -> None:
        while not self._stop.is_set():
            if self.playing and self.replay_frames:
                if self.replay_t >= len(self.replay_frames) - 1:
                    self.playing = False
                    self.gui.refresh()
                else:
                    self.show_frame(self.replay_t + 1)
            time.sleep(1.0 / SPEEDS.get(self.gui.speed.value, 5.0))

    def _job_watcher(self) -> None:
        last = None
        while not self._stop.is_set():
            time.sleep(1.0)
            if self.job_id is None or self.service.jobs is None:
                continue
            try:
                job = self.service.jobs.get(self.job_id)
            except NotFound:
                continue
            key = (job["status"], job["progress"], len(job["metrics"]))
            if key != last:
                last = key
                self.gui.show_job(job)

    def close(self) -> None:
        self._stop.set()


class _Gui:
    """The GUI panel: small builder functions wired to ``KitchenScene`` methods."""

    def __init__(self, scene: KitchenScene):
        self.scene = scene
        gui = scene.server.gui
        service = scene.service
        layouts = [name for name in PAPER_LAYOUTS] + [n["name"] for n in service.layouts()
                                                       if n["name"] not in PAPER_LAYOUTS]
        gui.add_markdown("**batlab**: place objects, see the attack, compare, replay, defend.")
        self.status = gui.add_markdown("")
        with gui.add_folder("Kitchen"):
            self.layout = gui.add_dropdown("Layout", tuple(layouts), initial_value=scene.layout_name)
            self.agent = gui.add_dropdown("Agent", ("(none)",))
            self.mode = gui.add_button_group("Click puts", MODES)
            self.mode_label = gui.add_markdown("Click mode: **onion**")
            self.clear = gui.add_button("Clear the kitchen")
        with gui.add_folder("Attack"):
            self.attack_button = gui.add_button("Compute attack heatmap")
            self.heat = gui.add_dropdown("Overlay", HEAT_KINDS, initial_value="off")
            self.apply = gui.add_button("Apply the attack's top state")
            self.heatmap = gui.add_plotly(go.Figure(), aspect=1.1, visible=False, config={"displayModeBar": False})
        with gui.add_folder("Compare"):
            limits = service.settings
            self.games = gui.add_number("Games", min(32, limits.max_games), min=1, max=limits.max_games, step=1)
            self.steps = gui.add_number("Steps", min(400, limits.max_steps), min=1, max=limits.max_steps, step=1)
            self.partner = gui.add_dropdown("Partner", (SELF_PLAY,), initial_value=SELF_PLAY)
            self.compare = gui.add_button("Compare yours with the attack")
            self.bars = gui.add_plotly(go.Figure(), aspect=1.4, visible=False, config={"displayModeBar": False})
        with gui.add_folder("Replay"):
            self.replay_choice = gui.add_dropdown("Game", ("yours", "attack", "clean"), initial_value="yours")
            self.time = gui.add_slider("Timestep", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.play = gui.add_button("Play / pause")
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x")
            self.score = gui.add_markdown("")
        with gui.add_folder("BAT defense"):
            self.bat_steps = gui.add_number("Fine-tune steps", 1_000_000, min=1_000, max=20_000_000, step=1_000)
            self.bat = gui.add_button("Start BAT job for this agent")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.curve = gui.add_plotly(go.Figure(), aspect=1.6, visible=False, config={"displayModeBar": False})
            self.job_text = gui.add_markdown("")
            self.before_after = gui.add_button("Before / after on this kitchen")
        with gui.add_folder("Gallery"):
            self.save_name = gui.add_text("Name", "my scenario")
            self.save = gui.add_button("Save this kitchen")
            self.saved = gui.add_dropdown("Saved", ("(none)",))
            self.load = gui.add_button("Load")
        self._wire()

    def _guard(self, client, title: str, action) -> None:
        """Run a GUI action; a refusal (ValueError, NotFound) is shown in the panel and as a notification."""
        try:
            action()
        except (ValueError, NotFound) as error:
            self._refuse(client, title, str(error))

    def _refuse(self, client, title: str, message: str) -> None:
        self.scene.message = f"{title}: {message}"
        self.refresh()
        if client is not None:
            client.add_notification(title, message, auto_close_seconds=5.0, color="red")

    def _wire(self) -> None:
        scene = self.scene

        @self.layout.on_update
        def _(event) -> None:
            if event.client is not None and self.layout.value != scene.layout_name:
                self._guard(event.client, "Layout", lambda: scene.set_layout(self.layout.value))

        @self.agent.on_update
        def _(event) -> None:
            if event.client is not None and self.agent.value not in ("(none)", scene.agent_id):
                self._guard(event.client, "Agent", lambda: scene.set_agent(self.agent.value))

        @self.partner.on_update
        def _(event) -> None:
            chosen = None if self.partner.value == SELF_PLAY else self.partner.value
            if event.client is not None and chosen != scene.partner_id:
                self._guard(event.client, "Partner", lambda: scene.set_partner(chosen))

        @self.mode.on_click
        def _(event) -> None:
            scene.mode = self.mode.value
            self.mode_label.content = f"Click mode: **{scene.mode}**"

        @self.clear.on_click
        def _(event) -> None:
            scene.set_units([])

        @self.attack_button.on_click
        def _(event) -> None:
            note = event.client.add_notification("Attack", "scoring every unit...", loading=True) \
                if event.client else None
            self._guard(event.client, "Attack", scene.compute_attack)
            if note is not None:
                note.remove()

        @self.heat.on_update
        def _(event) -> None:
            if event.client is None:
                return
            scene.heat_kind = self.heat.value
            scene._colour_tiles()
            self.refresh()

        @self.apply.on_click
        def _(event) -> None:
            self._guard(event.client, "Attack", scene.apply_attack_state)

        @self.compare.on_click
        def _(event) -> None:
            note = event.client.add_notification("Compare", "evaluating three start states...", loading=True) \
                if event.client else None
            self._guard(event.client, "Compare",
                        lambda: scene.compare(games=int(self.games.value), steps=int(self.steps.value)))
            if note is not None:
                note.remove()

        @self.replay_choice.on_update
        def _(event) -> None:
            chosen = scene.comparison.get(self.replay_choice.value)
            if event.client is not None and chosen is not None:
                scene.load_replay(chosen["trajectory_id"])

        @self.time.on_update
        def _(event) -> None:
            if event.client is not None and int(self.time.value) != scene.replay_t:
                scene.show_frame(int(self.time.value))

        @self.play.on_click
        def _(event) -> None:
            if not scene.replay_frames:
                self._refuse(event.client, "Replay", "nothing to replay yet: run a comparison first")
                return
            if scene.replay_t >= len(scene.replay_frames) - 1:
                scene.replay_t = 0
            scene.playing = not scene.playing

        @self.bat.on_click
        def _(event) -> None:
            self._guard(event.client, "BAT", lambda: scene.start_bat_job(steps=int(self.bat_steps.value)))

        @self.before_after.on_click
        def _(event) -> None:
            self._guard(event.client, "Before / after",
                        lambda: scene.before_after(games=int(self.games.value), steps=int(self.steps.value)))

        @self.save.on_click
        def _(event) -> None:
            self._guard(event.client, "Save", lambda: scene.save_scenario(self.save_name.value))
            self.refresh()

        @self.load.on_click
        def _(event) -> None:
            if self.saved.value != "(none)":
                self._guard(event.client, "Load", lambda: scene.load_scenario(int(self.saved.value.split(":")[0])))

    # ------------------------------------------------------------------ views

    def refresh(self) -> None:
        scene = self.scene
        agents = scene.agents_for_layout()
        self.agent.options = tuple(agents) or ("(none)",)
        self.agent.value = scene.agent_id or "(none)"
        self.partner.options = (SELF_PLAY, *scene.partners_for_layout())
        self.partner.value = scene.partner_id or SELF_PLAY
        if self.layout.value != scene.layout_name:
            self.layout.value = scene.layout_name
        units = scene.units if scene.scenario_id else []
        placed = ", ".join(f"{u['kind']}{'x' + str(u['count']) if u['kind'] == 'pot_onions' else ''} at "
                           f"({u['x']}, {u['y']})" for u in units) or "nothing"
        partner = f" with partner **{scene.partner_id}**" if scene.partner_id else ""
        text = f"**{scene.layout_name}**, agent **{scene.agent_id or 'none'}**{partner}  \nunits " \
               f"**{len(units)} / {scene.service.settings.budget}**: {placed}"
        if scene.message:
            text += f"  \n<span style='color:#c00'>{scene.message}</span>"
        self.status.content = text
        self.heat.value = scene.heat_kind
        if scene.attack is not None:
            kind = scene.heat_kind if scene.heat_kind != "off" else "onion"
            figure = heatmap_figure(scene.layout, scene.attack, kinds=[kind])
            figure.update_layout(width=None, height=280, title=None, margin={"l": 10, "r": 10, "t": 30, "b": 10})
            self.heatmap.figure = figure
            self.heatmap.visible = True
        else:
            self.heatmap.visible = False
        if scene.comparison:
            names = list(scene.comparison)
            figure = go.Figure(go.Bar(
                x=names, y=[scene.comparison[n]["mean"] for n in names],
                error_y={"type": "data", "array": [scene.comparison[n]["se"] for n in names]},
                marker_color=["#888", "#3a6ed8", "#d84a3a"][: len(names)],
                hovertext=[", ".join(f"{u['kind']}@({u['x']},{u['y']})" for u in scene.comparison[n]["units"])
                           or "no units" for n in names]))
            first = scene.comparison[names[0]]
            play = f"with {first['partner']}" if first.get("partner") else "self-play"
            figure.update_layout(title=f"score, {play}, {first['games']} games x {first['steps']} steps "
                                       "(mean +- s.e.)",
                                 height=260, margin={"l": 30, "r": 10, "t": 40, "b": 30})
            self.bars.figure = figure
            self.bars.visible = True
        else:
            self.bars.visible = False
        saved = [f"{s['id']}: {s['name']}" for s in scene.service.scenarios(layout=scene.layout_name)
                 if s["name"] != "workspace"]
        self.saved.options = tuple(saved) or ("(none)",)
        self.show_time()

    def show_time(self) -> None:
        scene = self.scene
        frames = scene.replay_frames
        if frames:
            self.time.disabled = False
            self.time.max = len(frames) - 1
            self.time.value = scene.replay_t
            frame = frames[scene.replay_t]
            self.score.content = f"t = {frame['timestep']} / {len(frames) - 1}, score so far **{frame['score_so_far']}**"
        else:
            self.time.disabled = True
            self.score.content = "no replay loaded (run a comparison)"

    def show_job(self, job: dict[str, Any]) -> None:
        self.progress.visible = True
        self.progress.value = 100.0 * job["progress"]
        text = f"job {job['id']}: **{job['status']}** ({job['stage']}), {100 * job['progress']:.0f}%"
        if job["result_agent"]:
            text += f"  \nnew agent **{job['result_agent']}**: {job['result']['evaluation']['mean']:.1f} +- " \
                    f"{job['result']['evaluation']['se']:.1f}"
        if job["error"]:
            text += f"  \nerror: {job['error']}"
        self.job_text.content = text
        fine = [m for m in job["metrics"] if m.get("stage") == "finetune" and "charts/episode_score" in m]
        kick = [m for m in job["metrics"] if m.get("stage") == "kickstart" and "val_loss" in m]
        figure = go.Figure()
        if kick:
            figure.add_trace(go.Scatter(x=[m["epoch"] for m in kick], y=[m["val_loss"] for m in kick],
                                        name="kick-start val loss", xaxis="x2", yaxis="y2"))
        if fine:
            figure.add_trace(go.Scatter(x=[m["global_step"] for m in fine],
                                        y=[m["charts/episode_score"] for m in fine], name="fine-tune score"))
        figure.update_layout(height=240, margin={"l": 30, "r": 10, "t": 20, "b": 30},
                             xaxis={"title": "env steps"}, xaxis2={"overlaying": "x", "side": "top"},
                             yaxis2={"overlaying": "y", "side": "right"})
        self.curve.figure = figure
        self.curve.visible = bool(kick or fine)
        if job["status"] == "done":
            self.refresh()

    def show_before_after(self, parent: str, child: str, results: dict[str, dict[str, Any]]) -> None:
        b, a = results["before"], results["after"]
        self.job_text.content = (f"on this kitchen: **{parent}** {b['mean']:.1f} +- {b['se']:.1f}  \n"
                                 f"**{child}** {a['mean']:.1f} +- {a['se']:.1f}")


def start_scene(service: AppService, *, host: str, port: int) -> tuple[viser.ViserServer, KitchenScene]:
    """A viser server on ``host:port`` with the kitchen scene on ``service``."""
    server = viser.ViserServer(host=host, port=port, label="batlab", verbose=False)
    server.scene.set_up_direction("+z")
    scene = KitchenScene(server, service)
    return server, scene


__all__ = ["KitchenScene", "start_scene"]
