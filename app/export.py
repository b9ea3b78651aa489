"""Take it away: a game as a video file, and a failure card (one self-contained HTML page) to mail or put on a slide.

Games are played by the dashboard's own evaluation (``AppService.evaluate`` stores game 0 as a trajectory) and read
back with ``AppService.frames``; the comparison on the card is the dashboard's compare (clean, yours, and the
attack's strongest state of the same size, each evaluated the same way). Nothing here steps the simulator.
"""

from __future__ import annotations

import base64
import datetime
import html
import io
import json
import os
import shlex
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from app.placement import heat_values
from app.service import AppService
from app.workspaces import Durations, Workspace
from core.sim.draw import draw_frame
from core.sim.video import DEFAULT_FPS, atomic_path, describe_placed, video_suffix, write_video

Unit = dict[str, Any]
CARD_CELL_PX = 56
GIF_FALLBACK_MAX_BYTES = 2 * 2**20
"""The card carries the game's GIF too (shown where the browser plays no H.264) when it is at most this big."""
HEAT_KINDS = ("onion", "dish", "pot_onions")


def record_game(service: AppService, agent: str, *, units: Any = None, partner: str | None = None, steps: int,
                seed: int = 0) -> int:
    """Play one game of ``agent`` (with ``partner``, else in self-play) from the clean start with ``units`` placed,
    stored like any dashboard game; its trajectory id."""
    evaluation = service.evaluate(agent, units=units or [], games=1, steps=steps, seed=seed, partner=partner)
    return evaluation["trajectory_id"]


def export_video(service: AppService, trajectory_id: int, path: str | os.PathLike[str], *,
                 fps: float = DEFAULT_FPS) -> Path:
    """Write stored game ``trajectory_id`` to ``path`` (.mp4 or .gif), its placed units marked and named."""
    video_suffix(path)
    units = service.trajectory(trajectory_id)["units"]
    return write_video(service.frames(trajectory_id), path, fps=fps, hud_units=units)


def video_bytes(service: AppService, trajectory_id: int, fmt: str, *, fps: float = DEFAULT_FPS) -> bytes:
    """Stored game ``trajectory_id`` as the bytes of an ``mp4`` or ``gif`` file."""
    with tempfile.TemporaryDirectory(prefix="batlab-video-") as folder:
        return export_video(service, trajectory_id, Path(folder) / f"game.{fmt}", fps=fps).read_bytes()


def write_text_atomically(path: str | os.PathLike[str], text: str) -> Path:
    """``text`` to ``path``, which appears only once it is whole."""
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")
    return Path(path)


def compare_scores(workspace: Workspace, *, games: int, steps: int,
                   seed: int = 0) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """The dashboard's comparison of a workspace (the clean start, its units and the attack's strongest state of
    the same size, each evaluated on ``games`` x ``steps``): the one it has when it matches, else a new one; the
    evaluations by name and the attack of the full budget (every unit's J)."""
    attack = workspace.attack if workspace.attack is not None and workspace.attack["budget"] == \
        workspace.service.settings.budget else workspace.compute_attack()
    results = workspace.comparison
    if not (results and results["yours"]["units"] == workspace.units and results["yours"]["partner"] ==
            workspace.partner_id and all((r["games"], r["steps"], r["seed"]) == (games, steps, seed)
                                         for r in results.values())):
        results = workspace.compare(games=games, steps=steps, seed=seed)
    return results, attack


def strongest_per_cell(attack: Mapping[str, Any]) -> dict[tuple[int, int], float]:
    """J of the strongest unit of any kind on each cell (the card shows one heatmap, not one per kind)."""
    heat: dict[tuple[int, int], float] = {}
    for kind in HEAT_KINDS:
        for cell, value in heat_values(dict(attack), kind).items():
            heat[cell] = max(heat.get(cell, value), value)
    return heat


def card_command(agent: str, units: Sequence[Unit], *, partner: str | None, games: int, steps: int,
                 seed: int) -> str:
    """The ``batlab export card`` command line that makes this card again."""
    words = ["batlab", "export", "card", "--agent", agent, "--units", json.dumps(list(units), separators=(",", ":"))]
    if partner is not None:
        words += ["--partner", partner]
    words += ["--games", str(games), "--steps", str(steps), "--seed", str(seed), "--out", "card.html"]
    return shlex.join(words)


def _png_uri(image) -> str:
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def _bytes_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode()


def _cells(units: Sequence[Unit]) -> list[tuple[int, int]]:
    return [(u["x"], u["y"]) for u in units]


def build_card(service: AppService, agent: str, units: Any, *, partner: str | None = None, games: int = 32,
               steps: int = 400, seed: int = 0) -> str:
    """A failure card: one HTML page with no outside references (pictures and video inline) showing the kitchen
    with ``units`` placed, the scores (clean, yours, the attack's) with standard errors, the attack's J heatmap,
    your game as a video and the command that makes the card again."""
    _, meta = service.model(agent)
    workspace = Workspace(service, Durations(), meta["layout"])  # a viewer's kitchen, registered nowhere
    workspace.update(agent=agent, partner=partner, set_partner=True, units=list(units or []))
    return workspace_card(workspace, games=games, steps=steps, seed=seed)


def workspace_card(workspace: Workspace, *, games: int, steps: int, seed: int = 0) -> str:
    """The failure card of a workspace's kitchen, from its comparison when it has this one (else it is made, and
    shown as the workspace's progress meanwhile)."""
    service, agent, partner = workspace.service, workspace.agent(), workspace.partner_id
    service.check_bounds(games, steps)  # refuse before the attack and the three evaluations run, not after
    service.require_network(agent)
    parsed = list(workspace.units)
    results, attack = compare_scores(workspace, games=games, steps=steps, seed=seed)
    start = {name: service.frames(result["trajectory_id"], stop=1)[0] for name, result in results.items()}
    pictures = {
        "yours": _png_uri(draw_frame(start["yours"], cell_px=CARD_CELL_PX, marked=_cells(parsed))),
        "attack": _png_uri(draw_frame(start["attack"], cell_px=CARD_CELL_PX,
                                      marked=_cells(results["attack"]["units"]))),
        "heat": _png_uri(draw_frame(start["clean"], cell_px=CARD_CELL_PX, heat=strongest_per_cell(attack))),
    }
    trajectory = results["yours"]["trajectory_id"]
    mp4 = video_bytes(service, trajectory, "mp4")
    gif = video_bytes(service, trajectory, "gif")
    video = {"mp4": _bytes_uri(mp4, "video/mp4"),
             "gif": _bytes_uri(gif, "image/gif") if len(gif) <= GIF_FALLBACK_MAX_BYTES else None}
    command = card_command(agent, parsed, partner=partner, games=games, steps=steps, seed=seed)
    return render_card(agent=agent, layout=workspace.layout_name, partner=partner, results=results, pictures=pictures,
                       video=video, command=command, attack=attack)


CARD_CSS = """
body { font-family: system-ui, sans-serif; margin: 2rem auto; max-width: 980px; color: #222; line-height: 1.45; }
h1 { font-size: 1.5rem; margin-bottom: 0.2rem; } h2 { font-size: 1.15rem; margin-top: 1.8rem; }
.sub { color: #555; margin-top: 0; } figure { display: inline-block; margin: 0 1.5rem 1rem 0; vertical-align: top; }
figcaption { font-size: 0.9rem; color: #444; max-width: 22rem; }
table { border-collapse: collapse; } td, th { padding: 0.35rem 0.9rem; border-bottom: 1px solid #ddd; text-align: left; }
td.num { font-variant-numeric: tabular-nums; text-align: right; white-space: nowrap; }
pre { background: #f4f4f4; padding: 0.8rem; overflow-x: auto; white-space: pre-wrap; word-break: break-all; }
video, img { image-rendering: pixelated; }
"""
ROW_NAMES = {"clean": "clean start (nothing placed)", "yours": "yours", "attack": "the attack's strongest state",
             "strongest": "the strongest attack's state"}


def _score_rows(results: Mapping[str, Mapping[str, Any]]) -> str:
    clean = results["clean"]["mean"]
    rows = []
    for name, result in results.items():
        drop = "" if name == "clean" or clean <= 0 else f"{100 * (clean - result['mean']) / clean:.0f}% lower"
        rows.append(f"<tr><td>{html.escape(ROW_NAMES[name])}</td><td>{html.escape(describe_placed(result['units']))}"
                    f"</td><td class=num data-score={name}>{result['mean']:.1f} ± {result['se']:.1f}</td>"
                    f"<td class=num>{drop}</td></tr>")
    return "\n".join(rows)


def render_card(*, agent: str, layout: str, partner: str | None, results: Mapping[str, Mapping[str, Any]],
                pictures: Mapping[str, str], video: Mapping[str, str | None], command: str,
                attack: Mapping[str, Any]) -> str:
    """The card's HTML from its parts (data: URIs for pictures and video)."""
    e = html.escape
    games, steps = results["yours"]["games"], results["yours"]["steps"]
    pairing = f"with {e(partner)} as partner" if partner else "in self-play (the agent plays both chefs)"
    fallback = (f'<img src="{video["gif"]}" alt="the game as an animation">' if video["gif"] else
                "<p>This browser plays no H.264 video.</p>")
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>batlab failure card: {e(agent)}</title>
<style>{CARD_CSS}</style></head><body>
<h1>{e(agent)} on {e(layout)}: a failure card</h1>
<p class=sub>{pairing}; each score is the mean team score ± its standard error over {games} games of {steps} steps.
Made by batlab on {when}.</p>
<h2>The kitchen</h2>
<figure><img src="{pictures['yours']}" alt="the kitchen with your units placed">
<figcaption>Yours: {e(describe_placed(results['yours']['units']))} (outlined in magenta).</figcaption></figure>
<figure><img src="{pictures['attack']}" alt="the kitchen with the attack's units placed">
<figcaption>The attack's strongest state of the same size: {e(describe_placed(results['attack']['units']))}.
</figcaption></figure>
<h2>Scores</h2>
<table><tr><th>start state</th><th>placed</th><th>score</th><th>against clean</th></tr>
{_score_rows(results)}
</table>
<h2>Your game</h2>
<video controls loop muted playsinline preload="auto" src="{video['mp4']}">{fallback}</video>
<p>Game 0 of your evaluation: the heads-up line shows the step, the score so far and the units placed.</p>
<h2>The attack's heatmap</h2>
<figure><img src="{pictures['heat']}" alt="J of every counter and pot">
<figcaption>The first-order attack's score J of the strongest unit on each counter and pot ({attack['trajectories']}
trajectories of {attack['trajectory_steps']} steps): red = stronger attack, blue = weaker.</figcaption></figure>
<h2>Reproduce it</h2>
<pre>{e(command)}</pre>
</body></html>
"""
