"""The layout registry: the built-ins (five classic overcooked_ai layouts, the paper's six, five reconstructed) and
the user's kitchens (``.layout`` files under ``core.paths.user_layouts_root()``, imported or drawn).

The classic grids are those of overcooked_ai's layout files. The paper (Wang & Liu) shows its layouts only as images;
``coordination_ring`` is the classic one, and ``cross``, ``double_rings``, ``double_counters``, ``matrix`` and
``clear_divider`` are batlab's reconstructions named after the paper's layouts, so scores on them are only indicative
of the paper's.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from collections.abc import Mapping
from datetime import UTC, datetime
from functools import cache
from pathlib import Path
from typing import Any

from core.errors import Refused
from core.paths import user_layouts_root
from core.sim.layout import Layout
from core.sim.layout_files import MAX_LAYOUT_FILE_BYTES, layout_to_file, parse_layout_file, read_layout_file

CLASSIC_GRIDS: dict[str, tuple[str, ...]] = {
    "cramped_room": (
        "XXPXX",
        "O  2O",
        "X1  X",
        "XDXSX",
    ),
    "asymmetric_advantages": (
        "XXXXXXXXX",
        "O XSXOX S",
        "X   P 1 X",
        "X2  P   X",
        "XXXDXDXXX",
    ),
    "coordination_ring": (
        "XXXPX",
        "X 1 P",
        "D2X X",
        "O   X",
        "XOSXX",
    ),
    "forced_coordination": (
        "XXXPX",
        "O X1P",
        "O2X X",
        "D X X",
        "XXXSX",
    ),
    "counter_circuit_o_1order": (
        "XXXPPXXX",
        "X  2   X",
        "D XXXX S",
        "X  1   X",
        "XXXOOXXX",
    ),
}

PAPER_GRIDS: dict[str, tuple[str, ...]] = {
    "coordination_ring": CLASSIC_GRIDS["coordination_ring"],
    "cross": (
        "XXXPXXX",
        "XXX XXX",
        "XX 1 XX",
        "O     P",
        "XX 2 XX",
        "XXX SXX",
        "XXXDXXX",
    ),
    "double_rings": (
        "XXXPXPXXX",
        "X 1   2 X",
        "D XX XX S",
        "X       X",
        "XXOXXXOXX",
    ),
    "double_counters": (
        "XXXPPXXX",
        "X  1   X",
        "D XXXX S",
        "X      X",
        "X XXXX X",
        "X  2   X",
        "XXXOOXXX",
    ),
    "matrix": (
        "XXXPXPXXX",
        "X 1     X",
        "O X X X D",
        "X       X",
        "D X X X O",
        "X     2 X",
        "XXXSXSXXX",
    ),
    "clear_divider": (
        "XXPXXXPXX",
        "O 1 X 2 O",
        "X   X   X",
        "D   X   D",
        "XXSXXXSXX",
    ),
}

PAPER_LAYOUTS: tuple[str, ...] = tuple(PAPER_GRIDS)
CLASSIC_LAYOUTS: tuple[str, ...] = tuple(CLASSIC_GRIDS)
RECONSTRUCTED_LAYOUTS: frozenset[str] = frozenset(PAPER_LAYOUTS) - frozenset(CLASSIC_LAYOUTS)
ALL_GRIDS: dict[str, tuple[str, ...]] = {**CLASSIC_GRIDS, **PAPER_GRIDS}
LAYOUT_NAMES: tuple[str, ...] = tuple(ALL_GRIDS)


USER_LAYOUT_NAME = re.compile(r"[a-z0-9_]+")
SOURCE_LAYOUT_FILE = "overcooked_ai .layout"
"""Sidecar ``format`` of a kitchen imported from a ``.layout`` file."""
SOURCE_DRAWN = "drawn"
"""Sidecar ``format`` of a kitchen drawn on a grid editor."""
_user_cache: dict[tuple[str, int, int], Layout] = {}


@cache
def _builtin_layout(name: str) -> Layout:
    return Layout.from_grid(ALL_GRIDS[name], name=name)


def user_layout_path(name: str) -> Path:
    """Where the user kitchen ``name`` lives: ``user_layouts_root()/<name>.layout``."""
    return user_layouts_root() / f"{name}.layout"


def _user_names() -> list[str]:
    root = user_layouts_root()
    if not root.is_dir():
        return []
    return sorted(path.stem for path in root.glob("*.layout")
                  if USER_LAYOUT_NAME.fullmatch(path.stem) and path.stem not in ALL_GRIDS)


def layout_names() -> tuple[str, ...]:
    """Every known layout: the built-ins (``LAYOUT_NAMES``), then the user's kitchens, sorted."""
    return LAYOUT_NAMES + tuple(_user_names())


def load_layout(name: str) -> Layout:
    """The built-in or user layout called ``name``; ``Refused`` listing the known names otherwise.

    A user layout is cached by its file's path, modification time and size, so another ``BATLAB_HOME`` (tests set
    one per test) or a rewritten file is read afresh, never served from the cache.
    """
    if name in ALL_GRIDS:
        return _builtin_layout(name)
    path = user_layout_path(name) if isinstance(name, str) and USER_LAYOUT_NAME.fullmatch(name) else None
    try:
        stat = path.stat() if path is not None else None
    except FileNotFoundError:
        stat = None
    if path is None or stat is None:
        raise Refused(f"unknown layout {name!r}; known layouts: {', '.join(layout_names())}")
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    if key not in _user_cache:
        if len(_user_cache) >= 256:  # one entry per file version seen; tests make a new home each
            _user_cache.clear()
        _user_cache[key] = parse_layout_file(path.read_text(encoding="utf-8"), name=name)
    return _user_cache[key]


def read_user_sidecar(name: str) -> dict[str, Any] | None:
    """The ``.json`` sidecar of user layout ``name`` (how it was made), or None."""
    path = user_layout_path(name).with_suffix(".json")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def describe_layout(name: str) -> str:
    """One line of provenance for a built-in or user layout."""
    if name in RECONSTRUCTED_LAYOUTS:
        return "paper layout (batlab reconstruction; the paper's grid is not public)"
    if name in PAPER_LAYOUTS:
        return "paper layout and classic overcooked_ai layout"
    if name in ALL_GRIDS:
        return "classic overcooked_ai layout"
    sidecar = read_user_sidecar(name) or {}
    made_by = sidecar.get("made_by", "unknown")
    if sidecar.get("format") == SOURCE_LAYOUT_FILE:
        return f"imported from overcooked_ai .layout ({made_by})"
    if sidecar.get("format") == SOURCE_DRAWN:
        return f"drawn in the {made_by}" if made_by == "dashboard" else f"drawn ({made_by})"
    return f"user layout ({sidecar.get('format', 'unknown source')}, {made_by})"


def _check_new_name(name: str) -> None:
    if not isinstance(name, str) or not USER_LAYOUT_NAME.fullmatch(name):
        raise Refused(f"layout name {name!r}: use lowercase letters, digits and underscores ([a-z0-9_]+)")
    if name in ALL_GRIDS:
        raise Refused(f"layout name {name!r} is a built-in layout; choose another name")
    if user_layout_path(name).exists() or user_layout_path(name).with_suffix(".json").exists():
        raise Refused(f"a user layout called {name!r} exists already ({user_layout_path(name)}); choose another name")


def _write_new(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file, refusing to replace an existing ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.link(tmp, path)  # unlike a rename, a link never replaces what another writer just saved
    except FileExistsError:
        raise Refused(f"a user layout file {path.name} exists already; choose another name") from None
    finally:
        os.unlink(tmp)


def save_user_layout(layout: Layout, *, source: Mapping[str, Any]) -> Path:
    """Save ``layout`` as the user kitchen ``layout.name``: ``<name>.layout`` (overcooked_ai's format) and a
    ``<name>.json`` sidecar (``source``, e.g. format, sha256, ignored_keys, made_by; plus the creation time).

    Refused, with nothing written, for a bad or taken name or a layout that would not read back the same.
    """
    name = layout.name
    _check_new_name(name)
    if "made_by" not in source:
        raise Refused("save_user_layout: source must say who made the layout ('made_by', e.g. 'cli', 'dashboard')")
    text = layout_to_file(layout)
    if parse_layout_file(text, name=name) != layout:
        raise Refused(f"layout {name!r} does not survive the .layout round trip; not saved")
    sidecar = {"name": name, **source, "created": datetime.now(UTC).isoformat(timespec="seconds")}
    try:
        sidecar_text = json.dumps(sidecar, indent=2, sort_keys=True) + "\n"
    except (TypeError, ValueError) as error:
        raise Refused(f"save_user_layout: source is not JSON data: {error}") from None
    path = user_layout_path(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_new(path.with_suffix(".json"), sidecar_text)
    try:
        _write_new(path, text)  # last: a .layout appears only with its sidecar beside it
    except BaseException:
        path.with_suffix(".json").unlink(missing_ok=True)
        raise
    return path


def import_layout_file(path_or_text: str | bytes | Path, *, name: str | None = None, made_by: str) -> Layout:
    """Parse an overcooked_ai ``.layout`` file (a ``Path``, or its text as ``str``/``bytes``) and save it as a user
    kitchen called ``name`` (default: the file's stem). Refused, with nothing written, for a bad file or name."""
    if isinstance(path_or_text, Path):
        if name is None:
            name = path_or_text.stem
        try:
            size = path_or_text.stat().st_size
        except OSError as error:
            raise Refused(f"cannot read {path_or_text}: {error.strerror}") from None
        if size > MAX_LAYOUT_FILE_BYTES:
            raise Refused(f"{path_or_text} is {size} bytes, over the {MAX_LAYOUT_FILE_BYTES} byte limit")
        data = path_or_text.read_bytes()
    else:
        if name is None:
            raise Refused("import_layout_file: a name is needed when the file's text is given")
        data = path_or_text.encode("utf-8") if isinstance(path_or_text, str) else bytes(path_or_text)
    if len(data) > MAX_LAYOUT_FILE_BYTES:
        raise Refused(f"the .layout file is {len(data)} bytes, over the {MAX_LAYOUT_FILE_BYTES} byte limit")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise Refused(f"the .layout file is not UTF-8 text: {error}") from None
    _check_new_name(name)
    parsed = read_layout_file(text, name=name)
    save_user_layout(parsed.layout, source={
        "format": SOURCE_LAYOUT_FILE, "sha256": hashlib.sha256(data).hexdigest(),
        "file": path_or_text.name if isinstance(path_or_text, Path) else None,
        "ignored_keys": list(parsed.ignored_keys), "made_by": made_by,
    })
    return parsed.layout
