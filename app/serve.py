"""``batlab serve``: FastAPI (uvicorn) and the viser scene in one process, on one application service."""

from __future__ import annotations

import uvicorn

from app.main import create_app
from app.service import AppService
from app.settings import Settings


def serve(settings: Settings) -> None:
    """Run until interrupted. The job workers are separate processes; the viser callbacks run on its own threads."""
    from core.agents.fast_path import apply_threads, fast_path

    path = fast_path()
    apply_threads(path.threads)  # evaluations and heatmaps in this process: 2 threads stall on 2 busy cores
    service = AppService(settings)
    app = create_app(settings, service=service)
    scene_server = None
    if settings.start_viser:
        from app.scene import start_scene

        scene_server, _scene = start_scene(service, host=settings.host, port=settings.viser_port,
                                           share_url=f"http://{settings.host}:{settings.api_port}")
        app.state.viser_url = f"http://{settings.host}:{scene_server.get_port()}"
    access = app.state.access
    print(f"batlab dashboard: http://{settings.host}:{settings.api_port}  (viser scene: {app.state.viser_url}, "
          f"API docs: http://{settings.host}:{settings.api_port}/docs)\n{path.describe()}\n{access.describe()}",
          flush=True)
    if access.generated:  # printed once: the presenter's page is http://HOST:PORT/?token=<value>
        print(f"token: {access.token}", flush=True)
    try:
        uvicorn.run(app, host=settings.host, port=settings.api_port, log_level="warning")
    finally:
        if scene_server is not None:
            scene_server.stop()
