"""``KitchenScene``: the viser server's clients, each shown its own workspace (``ClientView``), and the two background
threads (replay playback and task/job watching) shared by all workspaces; ``start_scene`` serves it.

Which workspace a browser gets is said by the path of its WebSocket, which the landing page sets through viser's
``?websocket=`` URL parameter: ``/w/<id>/<key>`` (the owner's workspace), ``/f/<id>`` (follow it, read-only); any
other path gets a fresh workspace of its own.
"""

from __future__ import annotations

import logging
import threading
import time

import viser

from app.access import scene_token
from app.placement import SPEEDS
from app.scene.view import ClientView
from app.service import AppService, NotFound
from app.workspaces import NotOwner, Workspace, Workspaces
from core.errors import Refused
from core.sim.layouts import PAPER_LAYOUTS, layout_names

LOG = logging.getLogger("batlab.scene")
TICK_S = 0.05
JOB_POLL_S = 1.0


def layout_choices() -> list[str]:
    """The paper's layouts first, then the other built-ins and the user's kitchens (imported or drawn)."""
    return [*PAPER_LAYOUTS, *(name for name in layout_names() if name not in PAPER_LAYOUTS)]


def connection_path(server: viser.ViserServer, client: viser.ClientHandle) -> str:
    """The path of the client's WebSocket request. viser does not expose it; its connection object has it."""
    try:
        return server._websock_server._live_connections[client.client_id].request.path
    except (AttributeError, KeyError) as error:  # a viser without these internals: every client gets its own
        LOG.warning("cannot read the WebSocket path of client %s (%r): it gets a fresh workspace",
                    client.client_id, error)
        return ""


class KitchenScene:
    """Every connected client's view, by client id, over the service's workspaces."""

    def __init__(self, server: viser.ViserServer, service: AppService, *, share_url: str | None = None):
        self.server, self.service, self.share_url = server, service, share_url
        settings = service.settings
        self.workspaces: Workspaces = service.workspaces or Workspaces(
            service, limit=settings.max_workspaces, idle_s=settings.workspace_idle_s)
        self.views: dict[int, ClientView] = {}
        self._lock = threading.Lock()
        server.on_client_connect(self.connect)
        server.on_client_disconnect(self.disconnect)
        self._stop = threading.Event()
        threading.Thread(target=self._tick, name="batlab-scene-tick", daemon=True).start()
        service.on_catalogue_change(self._catalogue_changed)

    def connect(self, client: viser.ClientHandle) -> None:
        path = connection_path(self.server, client)
        access = self.service.access
        presenter = access is None or access.token is None or access.allows_token(scene_token(path))
        if not presenter and not access.read_only:
            client.gui.add_markdown("**batlab**: this server requires its token. Open the dashboard's page with "
                                    "`?token=<token>` (printed when the server started).")
            return
        try:
            workspace, read_only = self.workspace_for(path)
        except (NotFound, Refused, NotOwner) as error:
            client.gui.add_markdown(f"**batlab**: {error}. Open the dashboard's page again for a new kitchen.")
            return
        view = ClientView(client, workspace, layouts=layout_choices(), read_only=read_only, share_url=self.share_url,
                          demo=not presenter)  # read-only demo mode: a viewer without the token explores only
        with self._lock:
            self.views[client.client_id] = view

    def disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self.views.pop(client.client_id, None)
        if view is not None:
            view.close()

    def workspace_for(self, path: str) -> tuple[Workspace, bool]:
        """(workspace, read-only) for a WebSocket path: ``/w/<id>/<key>``, ``/f/<id>``, else a new workspace."""
        parts = [p for p in path.partition("?")[0].split("/") if p]
        if len(parts) == 3 and parts[0] == "w":
            return self.workspaces.get(parts[1], key=parts[2]), False
        if len(parts) == 2 and parts[0] == "f":
            return self.workspaces.get(parts[1]), True
        return self.workspaces.create(), False

    def view(self, target: viser.ClientHandle | viser.ViserServer, workspace: Workspace | None = None, *,
             read_only: bool = False, demo: bool = False) -> ClientView:
        """A view of ``workspace`` (default: a new one) drawn on ``target``: what a connection gets, for tests."""
        return ClientView(target, workspace or self.workspaces.create(), layouts=layout_choices(),
                          read_only=read_only, share_url=self.share_url, demo=demo)

    # ------------------------------------------------------------------ background work

    def _tick(self) -> None:
        """Advance every playing replay at its speed; once a second, show the progress of long work and each
        workspace's job; expire idle workspaces."""
        last_frame: dict[str, float] = {}
        last_poll, jobs_seen = 0.0, {}
        while not self._stop.wait(TICK_S):
            now = time.monotonic()
            workspaces = self.workspaces.all()
            for ws in workspaces:
                if ws.replay is not None and ws.replay.playing and \
                        now - last_frame.get(ws.id, 0.0) >= 1.0 / SPEEDS[ws.speed]:
                    last_frame[ws.id] = now
                    ws.advance_replay()
            if now - last_poll < JOB_POLL_S:
                continue
            last_poll = now
            for ws in workspaces:
                if ws.task is not None:
                    ws.changed("task")
                job = ws.current_job()
                if job is not None:
                    key = (job["id"], job["status"], job["progress"], len(job["metrics"]))
                    if jobs_seen.get(ws.id) != key:
                        jobs_seen[ws.id] = key
                        ws.changed("job")
            for gone in self.workspaces.expire():
                last_frame.pop(gone, None)
                jobs_seen.pop(gone, None)

    def _catalogue_changed(self) -> None:
        """An uploaded agent or a new kitchen joins every view's dropdowns at once."""
        with self._lock:
            views = list(self.views.values())
        choices = layout_choices()
        for view in views:
            view.layouts = choices
            view.render()

    def close(self) -> None:
        """Stop the background thread."""
        self._stop.set()


def start_scene(service: AppService, *, host: str, port: int,
                share_url: str | None = None) -> tuple[viser.ViserServer, KitchenScene]:
    """A viser server on ``host:port`` giving each client its workspace; ``share_url``: the landing page's address
    (for presenter and share links)."""
    server = viser.ViserServer(host=host, port=port, label="batlab", verbose=False)
    server.scene.set_up_direction("+z")
    # The panel docked right of the canvas (a floating one covered the kitchen at 1280x720); no share button (it
    # uploads the scene to viser's servers).
    server.gui.configure_theme(control_width="medium", show_share_button=False, brand_color=(45, 59, 79))
    server.gui.main_panel.dock_right()
    return server, KitchenScene(server, service, share_url=share_url)
