"""Where batlab keeps what users bring (imported agents and kitchens): ``$BATLAB_HOME``, by default ``./var``.

The CLI and the dashboard share it (the dashboard's ``data_dir`` is the same folder unless told otherwise), so an
agent imported with ``batlab agents import`` is in the dashboard's pickers and a kitchen drawn in the dashboard is
usable from every command. ``set_user_root`` also sets the environment variable, so worker processes agree.
"""

from __future__ import annotations

import os
from pathlib import Path

HOME_ENV = "BATLAB_HOME"
DEFAULT_HOME = "var"


def user_root() -> Path:
    """The folder of user-brought files (``$BATLAB_HOME`` or ``./var``), absolute."""
    return Path(os.environ.get(HOME_ENV) or DEFAULT_HOME).resolve()


def user_agents_root() -> Path:
    """Imported agents: ``<root>/agents/<layout>/<name>.{onnx,safetensors,json}``."""
    return user_root() / "agents"


def user_layouts_root() -> Path:
    """Imported and drawn kitchens: ``<root>/layouts/<name>.layout`` (overcooked_ai's format) with a ``.json``."""
    return user_root() / "layouts"


def set_user_root(path: str | Path) -> None:
    """Make ``path`` the user root of this process and of the processes it starts."""
    os.environ[HOME_ENV] = str(Path(path).resolve())
