"""``ClientView``: one browser's view of one workspace: its own GUI panel and 3D kitchen (viser's per-client
handles), redrawn whenever the workspace changes. The owner's view is wired to change the workspace; a follower's
(the presenter's audience) shows the same workspace with every control disabled."""

from __future__ import annotations

import threading
from typing import Any, Protocol

import viser

from app.placement import heat_values
from app.scene import panels
from app.scene.kitchen import KitchenView, build_kitchen
from app.scene.wiring import wire_panels
from app.workspaces import Workspace
from core.sim.layout import Layout
from core.sim.perturb import units_from_json
from core.sim.render import frame_json


class Target(Protocol):
    """What a view draws on: a viser ``ClientHandle`` (a browser), or the ``ViserServer`` itself in tests."""

    gui: viser.GuiApi
    scene: viser.SceneApi


class ClientView:
    """The GUI and the kitchen of one client, kept equal to ``workspace``; ``close`` stops following it."""

    def __init__(self, target: Target, workspace: Workspace, *, layouts: list[str], read_only: bool = False,
                 share_url: str | None = None):
        self.target, self.workspace, self.read_only, self.share_url = target, workspace, read_only, share_url
        self.lock = threading.RLock()
        title = (f"**batlab**, following workspace `{workspace.id}` (read-only: the presenter drives)" if read_only
                 else "**batlab**: place onions and dishes, see the attack, compare, replay, defend.")
        self.gui = panels.build_panels(target.gui, layouts=layouts, layout=workspace.layout_name,
                                       limits=workspace.service.settings, title=title)
        self.layouts = layouts
        self.kitchen: KitchenView = self._build_kitchen()
        if read_only:
            panels.disable_all(self.gui)
        else:
            wire_panels(self)
        self.render()
        self._unsubscribe = workspace.subscribe(self.on_change)

    @property
    def client(self) -> Any:
        """The browser to notify (None when drawing on the server itself, as tests do)."""
        return self.target if isinstance(self.target, viser.ClientHandle) else None

    def _build_kitchen(self) -> KitchenView:
        layout = self.workspace.layout
        kitchen = build_kitchen(self.target.scene, layout, self.on_cell_click)
        camera_on(self.target, layout)
        return kitchen

    # ------------------------------------------------------------------ the workspace changed

    def on_change(self, _workspace: Workspace, what: str) -> None:
        with self.lock:
            if what == "layout":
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
            self.kitchen.paint_heat(heat_values(ws.attack, ws.heat_kind) if ws.replay is None else {})
            saved = [f"{s['id']}: {s['name']}" for s in ws.service.scenarios(layout=ws.layout_name)]
            panels.show_choices(self.gui, ws, layouts=self.layouts, agents=ws.agents_for_layout(),
                                partners=ws.partners_for_layout(), saved=saved)
            panels.show_status(self.gui.status, ws)
            panels.show_task(self.gui, ws)
            panels.show_heatmap(self.gui.attack, ws)
            panels.show_comparison(self.gui.compare, ws.comparison)
            panels.show_time(self.gui.replay, ws)
            self.gui.gallery.share.content = self.share_text()
            if self.read_only:
                panels.disable_all(self.gui)

    def show_frame(self) -> None:
        """The replay's frame at its timestep (the first game of several), else the kitchen's start state."""
        with self.lock, self.workspace.lock:
            ws = self.workspace
            if ws.live is not None:
                self.kitchen.show_frame(ws.live)
                return
            if ws.replay is None:
                start = ws.service.start_state(ws.layout_name, units_from_json(ws.units))
                self.kitchen.show_frame(frame_json(ws.layout, start))
                return
            frames = next(iter(ws.replay.games.values()))
            self.kitchen.show_frame(frames[min(ws.replay.t, len(frames) - 1)])
            panels.show_time(self.gui.replay, ws)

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
        from app.scene.wiring import guard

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

    def notify(self, title: str, message: str, *, color: str | None = None) -> None:
        client = self.client
        if client is not None:
            client.add_notification(title, message, auto_close_seconds=5.0, color=color)

    def close(self) -> None:
        """Stop following the workspace (the client is gone)."""
        self._unsubscribe()


def camera_on(target: Target, layout: Layout) -> None:
    """Look down at the kitchen's centre (the GUI panel is docked beside the canvas, never over it): this client's
    camera, or (on the server) the camera every new client starts with."""
    centre = ((layout.width - 1) / 2, -(layout.height - 1) / 2)
    position = (centre[0], centre[1] - 0.1, max(layout.width, layout.height * 1.6) * 1.05)
    look_at = (centre[0], centre[1], 0.0)
    camera = target.camera if isinstance(target, viser.ClientHandle) else target.initial_camera
    camera.position, camera.look_at = position, look_at
