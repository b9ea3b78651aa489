"""``batlab export``: a game as an MP4 or GIF (played now, or one stored by the dashboard) and a failure card."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli_config import fail
from core.errors import Refused

export_app = typer.Typer(help="Take a game away: as a video (MP4 or GIF) or as a failure card (one HTML file).",
                         no_args_is_help=True)

DataDir = Annotated[Path | None, typer.Option(
    help="The dashboard's folder (database, job-made agents); default as for batlab serve: $BATLAB_DATA_DIR, "
         "else $BATLAB_HOME, else var/.")]
Partner = Annotated[str | None, typer.Option(help="An agent of the same layout for chef 2 (default: self-play).")]
Seed = Annotated[int, typer.Option(min=0, help="Evaluation seed.")]


def _service(data_dir: Path | None):
    """The dashboard's service on its own folder (as ``batlab serve`` finds it), with no job worker."""
    from pydantic import ValidationError

    from app.service import AppService
    from app.settings import Settings

    try:
        settings = Settings(start_viser=False, **({} if data_dir is None else {"data_dir": data_dir}))
    except ValidationError as error:
        fail(f"bad setting: {error.errors()[0]['loc'][0]}: {error.errors()[0]['msg']}")
    return AppService(settings)


def _units(text: str | None) -> list[dict[str, Any]]:
    """``--units`` as JSON: a list of units, or an object with ``units`` (a scenario or attack state file's)."""
    if text is None:
        return []
    try:
        units = json.loads(text)
    except json.JSONDecodeError as error:
        fail(f"--units is not JSON: {error}")
    if isinstance(units, dict) and "units" in units:
        units = units["units"]
    if not isinstance(units, list):
        fail(f"--units must be a JSON list of units such as '[{{\"kind\": \"onion\", \"x\": 1, \"y\": 0}}]', "
             f"got {type(units).__name__}")
    return units


def _check_out(out: Path, suffixes: tuple[str, ...]) -> None:
    if out.suffix.lower() not in suffixes:
        fail(f"--out must end in {' or '.join(suffixes)}, got {out.name!r}")
    if not out.parent.is_dir():
        fail(f"--out's folder {str(out.parent)!r} does not exist")


@export_app.command("video")
def video_command(
    out: Annotated[Path, typer.Option(help="The video file: .mp4 (H.264) or .gif.")],
    agent: Annotated[str | None, typer.Option(help="Play one game of this agent now and record it.")] = None,
    trajectory: Annotated[int | None, typer.Option(min=1, help="Instead: a game stored by the dashboard.")] = None,
    units: Annotated[str | None, typer.Option(help="With --agent: units placed at the start, as JSON.")] = None,
    partner: Partner = None,
    steps: Annotated[int, typer.Option(help="With --agent: steps to play (the dashboard's max_steps at most).")]
    = 400,
    seed: Seed = 0,
    fps: Annotated[float, typer.Option(help="Video frames (game steps) per second.")] = 10.0,
    data_dir: DataDir = None,
):
    """Record a game as a video: one frame per step plus the start, with the step, score and units placed."""
    from app.export import export_video, record_game

    _check_out(out, (".mp4", ".gif"))
    if (agent is None) == (trajectory is None):
        fail("give --agent (play a game now) or --trajectory (a stored game), not both or neither")
    if trajectory is not None and (units is not None or partner is not None):
        fail("--units and --partner go with --agent; a stored game already has its own")
    parsed = _units(units)
    service = _service(data_dir)
    try:
        if agent is not None:
            trajectory = record_game(service, agent, units=parsed, partner=partner, steps=steps, seed=seed)
            typer.echo(f"played {steps} steps of {agent}; stored as trajectory {trajectory}")
        export_video(service, trajectory, out, fps=fps)
    except (Refused, LookupError) as error:
        fail(str(error))
    typer.echo(f"wrote {out}")


@export_app.command("card")
def card_command(
    agent: Annotated[str, typer.Option(help="The agent to show failing.")],
    out: Annotated[Path, typer.Option(help="The card: one self-contained .html file.")],
    units: Annotated[str, typer.Option(help="Your units placed at the start, as JSON.")] = "[]",
    partner: Partner = None,
    games: Annotated[int, typer.Option(help="Games per score.")] = 32,
    steps: Annotated[int, typer.Option(help="Steps per game.")] = 400,
    seed: Seed = 0,
    data_dir: DataDir = None,
):
    """A failure card: the kitchen with your units, the scores (clean, yours, the attack's) with standard errors,
    the attack's heatmap, your game's video and the command that makes it again."""
    from app.export import build_card, write_text_atomically

    _check_out(out, (".html", ".htm"))
    parsed = _units(units)
    service = _service(data_dir)
    try:
        page = build_card(service, agent, parsed, partner=partner, games=games, steps=steps, seed=seed)
        write_text_atomically(out, page)
    except (Refused, LookupError) as error:
        fail(str(error))
    typer.echo(f"wrote {out} ({len(page) // 1024} KiB)")
