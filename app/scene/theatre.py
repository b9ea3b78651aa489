"""Games played side by side in the 3D kitchen: ``Theatre`` shows named games (clean, yours, the attack's) in
kitchens standing in a row on one shared timeline, each with its score so far; ``score_race_figure`` draws the
scores against the step, with a marker where each game served its last soup (where its score stalls).

Frames are ``AppService.frames`` dicts (``core.sim.render.frame_json`` plus ``score_so_far``). The module holds no
server-wide state: a theatre lives in the ``viser.SceneApi`` it is given (``server.scene`` or a client's).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from typing import Any

import plotly.graph_objects as go
import viser

from app.scene.kitchen import (
    KITCHEN_GAP,
    KitchenView,
    aim_camera,
    build_kitchen,
    side_by_side_camera,
    side_by_side_offsets,
)
from app.scene.style import game_colour, hex_colour
from core.errors import Refused
from core.sim.layout import Cell, Layout

Frame = dict[str, Any]


def score_curve(frames: list[Frame]) -> list[int]:
    """The score so far at each frame (frame t: after t steps)."""
    missing = next((t for t, frame in enumerate(frames) if "score_so_far" not in frame), None)
    if missing is not None:
        raise Refused(f"frame {missing} has no score_so_far: use AppService.frames, which adds it")
    return [int(frame["score_so_far"]) for frame in frames]


def last_serve_step(frames: list[Frame]) -> int | None:
    """The step at which the last soup was served: the first frame showing the final score (after that the score
    stalls); None when no soup was served."""
    curve = score_curve(frames)
    if not curve or curve[-1] == curve[0]:
        return None
    return curve.index(curve[-1])


def score_race_figure(games: Mapping[str, list[Frame]], t: float) -> go.Figure:
    """Score so far against the step for each game (one colour per game, as the compare bars), a dotted line at
    step ``t`` and a marker where each game served its last soup."""
    figure = go.Figure()
    for i, (name, frames) in enumerate(games.items()):
        curve, colour = score_curve(frames), game_colour(name, i)
        figure.add_trace(go.Scatter(x=list(range(len(curve))), y=curve, mode="lines", name=f"{name} ({curve[-1]})",
                                    legendgroup=name, line={"color": colour, "width": 2.5, "shape": "hv"},
                                    hovertemplate=f"{name}<br>step %{{x}}: score %{{y}}<extra></extra>"))
        stall = last_serve_step(frames)
        if stall is not None:
            figure.add_trace(go.Scatter(
                x=[stall], y=[curve[stall]], mode="markers", name=f"{name}: last soup", legendgroup=name,
                showlegend=False, cliponaxis=False, marker={"color": colour, "size": 11, "symbol": "diamond",
                                          "line": {"color": "white", "width": 1}},
                hovertemplate=f"{name}: last soup served at step %{{x}} (score %{{y}})<extra></extra>"))
    figure.add_vline(x=t, line={"color": "#333", "width": 1, "dash": "dot"})
    figure.update_layout(xaxis_title="step", yaxis_title="score so far", template="plotly_white", height=260,
                         margin={"l": 50, "r": 15, "t": 30, "b": 40},
                         legend={"yanchor": "top", "y": 0.98, "x": 0.02, "bgcolor": "rgba(255,255,255,0.7)"})
    return figure


def cells_of(units: Iterable[Mapping[str, Any]]) -> list[Cell]:
    """The cells of unit perturbations (``{"kind", "x", "y", ...}``): what a theatre marks."""
    return [(int(unit["x"]), int(unit["y"])) for unit in units]


def _node_name(index: int, name: str) -> str:
    return f"{index}_{re.sub(r'[^A-Za-z0-9_-]+', '-', name)}"


class Theatre:
    """Named games in kitchens side by side (left to right in ``games``' order) on one timeline: ``show(t)`` shows
    step ``t`` in every kitchen (a game shorter than ``t`` shows its last frame; a fractional ``t`` moves the chefs
    part of the way to the next step). ``marked``: the cells to mark in each game's kitchen (its placed units)."""

    def __init__(self, scene: viser.SceneApi, layout: Layout, games: Mapping[str, list[Frame]], *,
                 marked: Mapping[str, Iterable[Cell]] | None = None, name: str = "/theatre",
                 gap: float = KITCHEN_GAP):
        marked = dict(marked or {})
        self._check(layout, games, marked)
        self.layout, self.gap = layout, gap
        self.games = {game: list(frames) for game, frames in games.items()}
        self.root = scene.add_frame(name, show_axes=False)
        offsets = side_by_side_offsets(layout, len(games), gap=gap)
        self.views: dict[str, KitchenView] = {}
        for i, (game, offset) in enumerate(zip(self.games, offsets, strict=True)):
            view = build_kitchen(scene, layout, None, name=f"{name}/{_node_name(i, game)}", offset=offset,
                                 title=game, accent=hex_colour(game_colour(game, i)))
            view.mark_cells(marked.get(game, ()))
            self.views[game] = view
        self.t = 0.0
        self.show(0)

    @staticmethod
    def _check(layout: Layout, games: Mapping[str, list[Frame]], marked: Mapping[str, Any]) -> None:
        if not games:
            raise Refused("a theatre needs at least one game")
        for game, frames in games.items():
            if not frames:
                raise Refused(f"game {game!r} has no frames")
            if frames[0].get("layout") != layout.name:
                raise Refused(f"game {game!r} is on {frames[0].get('layout')!r}, not {layout.name!r}")
        unknown = sorted(set(marked) - set(games))
        if unknown:
            raise Refused(f"marked cells for unknown games {unknown}; the games are {list(games)}")

    @property
    def length(self) -> int:
        """Frames on the shared timeline: the longest game's."""
        return max(len(frames) for frames in self.games.values())

    def show(self, t: float) -> None:
        """Show step ``t`` (clamped to the timeline) in every kitchen."""
        self.t = max(0.0, min(float(t), self.length - 1.0))
        whole = math.floor(self.t)
        for game, frames in self.games.items():
            index = min(whole, len(frames) - 1)
            fraction = self.t - whole if index + 1 < len(frames) else 0.0
            toward = frames[index + 1] if fraction > 0 else None
            self.views[game].show_frame(frames[index], toward=toward, fraction=fraction,
                                        final=index == len(frames) - 1)

    def frame(self, game: str) -> Frame:
        """The frame game ``game`` shows now."""
        frames = self.games[game]
        return frames[min(math.floor(self.t), len(frames) - 1)]

    def scores(self) -> dict[str, int]:
        """Each game's score so far at the current step."""
        return {game: int(self.frame(game)["score_so_far"]) for game in self.games}

    def figure(self) -> go.Figure:
        """The score race with the line at the current step."""
        return score_race_figure(self.games, self.t)

    def place_camera(self, target: viser.ViserServer | viser.ClientHandle, *, aspect: float = 1.6) -> None:
        """Aim ``target``'s camera (a client's, or a server's initial one) at all the kitchens."""
        aim_camera(target, side_by_side_camera(self.layout, len(self.games), gap=self.gap, aspect=aspect))

    def remove(self) -> None:
        """Remove every kitchen of the theatre (they hang off its root)."""
        self.root.remove()
