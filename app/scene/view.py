"""``ClientView``: one browser's view of one workspace: its own GUI panel and 3D kitchen (viser's per-client
handles), redrawn whenever the workspace changes. The owner's view is wired to change the workspace; a follower's
(the presenter's audience) shows the same workspace with every control disabled."""

from __future__ import annotations

import threading
from typing import Any, Protocol

import viser

from app.export import video_bytes, workspace_card
from app.placement import heat_values
from app.scene import panels
from app.scene.kitchen import KitchenView, build_kitchen, place_camera
from app.scene.theatre import Theatre, cells_of
from app.scene.wiring import guard, wire_panels
from app.workspaces import Replay, Workspace
from core.errors import Refused
from core.sim.perturb import units_from_json
from core.sim.render import frame_json

RACE_EVERY = 10  # while a replay plays, the score race is redrawn every this many steps (it is a whole figure)


class Target(Protocol):
    """What a view draws on: a viser ``ClientHandle`` (a browser), or the ``ViserServer`` itself in tests."""

    gui: viser.GuiApi
    scene: viser.SceneApi


class ClientView:
    """The GUI and the kitchen of one client, kept equal to ``workspace``; ``close`` stops following it."""

    def __init__(self, target: Target, workspace: Workspace, *, layouts: list[str], read_only: bool = False,
                 share_url: str | None = None, demo: bool = False):
        self.target, self.workspace, self.read_only, self.share_url = target, workspace, read_only, share_url
        self.demo = demo  # read-only demo mode, a viewer without the token: explore, but start no job, save nothing
        self.lock = threading.RLock()
        title = (f"**batlab**, following workspace `{workspace.id}` (read-only: the presenter drives)" if read_only
                 else "**batlab**: place onions and dishes, see the attack, compare, replay, defend.")
        self.gui = panels.build_panels(target.gui, layouts=layouts, layout=workspace.layout_name,
                                       limits=workspace.service.settings, title=title)
        self.layouts = layouts
        self.theatre: Theatre | None = None
        self._theatre_games: dict | None = None
        self.kitchen: KitchenView = self._build_kitchen()
        if read_only:
            panels.disable_all(self.gui)
        else:
            wire_panels(self)
            if demo:
                panels.disable_storing(self.gui)
        self.render()
        self._unsubscribe = workspace.subscribe(self.on_change)

    @property
    def client(self) -> Any:
        """The browser to notify (None when drawing on the server itself, as tests do)."""
        return self.target if isinstance(self.target, viser.ClientHandle) else None

    def _build_kitchen(self) -> KitchenView:
        layout = self.workspace.layout
        kitchen = build_kitchen(self.target.scene, layout, self.on_cell_click)
        place_camera(self.target, layout)
        return kitchen

    # ------------------------------------------------------------------ the workspace changed

    def on_change(self, _workspace: Workspace, what: str) -> None:
        with self.lock:
            if what == "layout":
                self._show_theatre(None)
                self.kitchen.remove()
                self.kitchen = self._build_kitchen()
                self.render()
            elif what == "frame":
                self.show_frame()
            elif what == "task":
                panels.show_task(self.gui, self.workspace)
            elif what == "job":
                self.show_job()
            else:
                self.render()

    def render(self) -> None:
        """Everything: the kitchen (its start state, or the replay's frame) with the overlay, and every panel."""
        with self.lock, self.workspace.lock:
            ws = self.workspace
            self.show_frame()
            self.kitchen.paint_heat(heat_values(ws.heat_attack(), ws.heat_kind, ws.heat_value)
                                    if ws.replay is None else {})
            saved = [f"{s['id']}: {s['name']}" for s in ws.service.scenarios(layout=ws.layout_name)]
            panels.show_choices(self.gui, ws, layouts=self.layouts, agents=ws.agents_for_layout(),
                                partners=ws.partners_for_layout(), saved=saved)
            panels.show_status(self.gui.status, ws)
            panels.show_task(self.gui, ws)
            panels.show_heatmap(self.gui.attack, ws)
            panels.show_comparison(self.gui.compare, ws.comparison)
            panels.show_replay_choices(self.gui.replay, ws.comparison)
            panels.show_strongest(self.gui.strongest, ws)
            panels.show_budget_curve(self.gui.curve, ws)
            panels.show_time(self.gui.replay, ws)
            self.gui.gallery.share.content = self.share_text()
            if self.read_only:
                panels.disable_all(self.gui)

    def show_frame(self) -> None:
        """What the kitchen shows now: a person's game being played, the replay at its step (several games side
        by side in a theatre, with their score race), or the start state with the placed units marked."""
        with self.lock, self.workspace.lock:
            ws = self.workspace
            replay = ws.replay
            self._show_theatre(replay if replay is not None and len(replay.games) > 1 else None)
            if ws.live is not None:
                self.kitchen.show_frame(ws.live, marked=cells_of(ws.units))
            elif replay is None:
                start = ws.service.start_state(ws.layout_name, units_from_json(ws.units))
                self.kitchen.show_frame(frame_json(ws.layout, start), marked=cells_of(ws.units))
            elif self.theatre is not None:
                self.theatre.show(replay.t)
                if not replay.playing or replay.t % RACE_EVERY == 0 or replay.t == replay.length - 1:
                    self.gui.replay.race.figure = self.theatre.figure()
            else:
                name, frames = next(iter(replay.games.items()))
                self.kitchen.show_frame(frames[min(replay.t, len(frames) - 1)], marked=replay.marked.get(name, []),
                                        final=replay.t >= len(frames) - 1)
            panels.show_time(self.gui.replay, ws)

    def _show_theatre(self, replay: Replay | None) -> None:
        """Build the theatre for ``replay``'s games (hiding the kitchen) when they are new; None: remove it and
        show the kitchen again."""
        if replay is not None and self.theatre is not None and self._theatre_games is replay.games:
            return
        if self.theatre is not None:
            self.theatre.remove()
            self.theatre, self._theatre_games = None, None
            self.kitchen.root.visible = True
            place_camera(self.target, self.workspace.layout)
        self.gui.replay.race.visible = replay is not None
        if replay is None:
            return
        self.kitchen.root.visible = False
        self.theatre = Theatre(self.target.scene, self.workspace.layout, replay.games, marked=replay.marked)
        self._theatre_games = replay.games
        self.theatre.place_camera(self.target, aspect=self._aspect())

    def _aspect(self) -> float:
        """The client's canvas width / height (1.6 before the browser has said)."""
        client = self.client
        aspect = getattr(client.camera, "aspect", None) if client is not None else None
        return float(aspect) if aspect else 1.6

    def share_text(self) -> str:
        if self.share_url is None:
            return ""
        return (f"Presenter link (others follow this kitchen, read-only): "
                f"[{self.share_url}/#follow={self.workspace.id}]({self.share_url}/#follow={self.workspace.id})")

    # ------------------------------------------------------------------ what the browser does

    def on_cell_click(self, event: Any, cell: tuple[int, int]) -> None:
        """A click on a tile, a pot or an object: the workspace's rule for the mode; a refusal is shown."""
        if self.read_only:
            return
        guard(self, getattr(event, "client", None), "Placement refused", lambda: self.workspace.click_cell(*cell))

    def show_job(self) -> None:
        """The workspace's BAT job: status, progress and curves; a finished one's agent joins the dropdown."""
        job = self.workspace.current_job()
        if job is not None:
            panels.show_job(self.gui.bat, job)
            if job["status"] == "done":
                self.render()

    def show_before_after(self, results: dict[str, dict[str, Any]]) -> None:
        job = self.workspace.current_job()
        assert job is not None  # before_after refuses without a finished job
        panels.show_before_after(self.gui.bat, job["spec"]["agent"], job["result_agent"], results)

    def saved(self, scenario: dict[str, Any]) -> None:
        """Say that a scenario was saved, and where its share link is."""
        link = f"/#scenario={scenario['id']}" if self.share_url is None else \
            f"{self.share_url}/#scenario={scenario['id']}"
        self.gui.gallery.share.content = f"saved **#{scenario['id']} {scenario['name']}**: share link {link}  \n" \
                                         f"{self.share_text()}"
        self.notify("Saved", f"#{scenario['id']} {scenario['name']}; share link {link}", color="green")

    def download_card(self) -> None:
        """The failure card of this kitchen, to the browser (from the comparison shown when there is one)."""
        games, steps = self._compared_size()
        page = workspace_card(self.workspace, games=games, steps=steps)
        self._download(f"batlab-card-{self.workspace.layout_name}.html", page.encode())

    def download_video(self) -> None:
        """Your game of the comparison shown as an MP4."""
        comparison = self.workspace.comparison
        if not comparison:
            raise Refused("no game yet: run a comparison first (its game 0 of your state is the video)")
        trajectory = comparison["yours"]["trajectory_id"]
        self._download(f"batlab-game-{trajectory}.mp4", video_bytes(self.workspace.service, trajectory, "mp4"))

    def _compared_size(self) -> tuple[int, int]:
        """The comparison's games and steps, or the Compare folder's."""
        comparison = self.workspace.comparison
        if comparison:
            return comparison["yours"]["games"], comparison["yours"]["steps"]
        return int(self.gui.compare.games.value), int(self.gui.compare.steps.value)

    def _download(self, filename: str, content: bytes) -> None:
        client = self.client
        if client is None:
            raise Refused("no browser to send the file to")
        client.send_file_download(filename, content)

    def notify(self, title: str, message: str, *, color: str | None = None) -> None:
        client = self.client
        if client is not None:
            client.add_notification(title, message, auto_close_seconds=5.0, color=color)

    def close(self) -> None:
        """Stop following the workspace (the client is gone)."""
        self._unsubscribe()

