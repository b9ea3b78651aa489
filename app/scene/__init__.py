"""The viser scene: each browser's own workspace drawn as a kitchen with our own primitives; hand placement of
objects, the attack heatmap overlay, the live comparison, replays side by side, BAT jobs and the gallery.

``app.workspaces`` holds each viewer's workspace; ``kitchen`` builds the 3D nodes once and updates them in place,
``panels`` builds the GUI, ``view.ClientView`` keeps one client's kitchen and GUI equal to its workspace,
``wiring`` connects the GUI to the workspace, ``controller.KitchenScene`` gives each connection its view.
"""

from __future__ import annotations

from app.scene.controller import KitchenScene, start_scene
from app.scene.style import SELF_PLAY, TERRAIN_COLOUR

__all__ = ["SELF_PLAY", "TERRAIN_COLOUR", "KitchenScene", "start_scene"]
