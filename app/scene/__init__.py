"""The viser scene: the kitchen drawn with our own primitives, hand placement of objects, the attack heatmap overlay,
the live human-versus-attack comparison, replays, BAT jobs and the scenario gallery.

``state`` holds the workspace, ``kitchen`` and ``panels`` build the 3D nodes and the GUI once and update them in
place, ``wiring`` connects the GUI to ``controller.KitchenScene`` (plain methods that tests drive), ``playback`` runs
the background threads. One shared workspace per server: every browser tab sees and edits the same kitchen.
"""

from __future__ import annotations

from app.scene.controller import KitchenScene, start_scene
from app.scene.style import SELF_PLAY, TERRAIN_COLOUR

__all__ = ["SELF_PLAY", "TERRAIN_COLOUR", "KitchenScene", "start_scene"]
