"""``batlab agents``: list the agents, import foreign ones (ONNX, safetensors, Python policies), export ours to ONNX."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from app.cli_config import fail
from core.errors import Refused

agents_app = typer.Typer(help="List, import and export agents.", invoke_without_command=True)


class ImportFormat(str, Enum):
    onnx = "onnx"
    safetensors = "safetensors"
    python = "python"


class ObsLayout(str, Enum):
    channels_first = "channels-first"
    channels_last = "channels-last"


class Output(str, Enum):
    logits = "logits"
    probs = "probs"
    log_probs = "log-probs"


@agents_app.callback()
def agents(ctx: typer.Context,
           as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False):
    """List the shipped, job-made and imported agents with their evaluated scores (``batlab agents``)."""
    if ctx.invoked_subcommand is None:
        list_command(as_json)


@agents_app.command("list")
def list_command(as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False):
    """List the shipped and imported agents with their evaluated scores."""
    from core.agents.registry import imported_agents, list_agents

    rows = list_agents() + [{**a, "source": "imported"} for a in imported_agents()]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    if not rows:
        typer.echo("no agents under checkpoints/ yet")
    for row in rows:
        ev = row.get("evaluation") or {}
        score = f"{ev['mean']:.1f} +- {ev['se']:.1f}" if "mean" in ev else "not evaluated"
        kind = f"imported {row.get('format', '?')}" if row.get("source") == "imported" else f"{row.get('steps')} steps"
        typer.echo(f"{row['id']:<32} {kind:>18}  {score}")


@agents_app.command("import")
def import_command(
    source: Annotated[str, typer.Argument(help="The agent file (.onnx, .safetensors) or, with --format python, "
                                               "the entry module:callable.")],
    layout: Annotated[str, typer.Option(help="The layout the agent plays (built-in or imported).")],
    name: Annotated[str, typer.Option(help="Its name: the agent becomes <layout>/<name>.")],
    fmt: Annotated[ImportFormat | None, typer.Option("--format", help="Default: from the file's suffix.")] = None,
    obs_layout: Annotated[ObsLayout, typer.Option(
        help="ONNX: the graph reads (N, 26, H, W) (channels-first) or (N, H, W, 26) (channels-last, "
             "overcooked_ai's and JaxMARL's order).")] = ObsLayout.channels_first,
    flatten: Annotated[bool, typer.Option(help="ONNX: the graph reads each observation flattened.")] = False,
    output: Annotated[Output, typer.Option(help="ONNX: the policy output is logits, probs or log-probs.")]
    = Output.logits,
    value_output: Annotated[str, typer.Option(
        help="ONNX: the value output's name, 'none', or 'auto' (the other output when there are two).")] = "auto",
    network: Annotated[str | None, typer.Option(
        help="safetensors: JSON of network fields to check against the weights, e.g. '{\"hidden_size\": 128}'.")]
    = None,
    allow_code: Annotated[bool, typer.Option(
        help="Python policies: run the entry's code (imports the module and calls it).")] = False,
):
    """Import a foreign agent: it is checked on its layout, refused with the reason, or stored with a sidecar."""
    from core.agents.imports.importer import ImportOptions, import_agent, import_python_agent
    from core.agents.registry import code_allowed

    try:
        if fmt == ImportFormat.python:
            row = import_python_agent(source, layout=layout, name=name, allow_code=allow_code or code_allowed())
        else:
            options = ImportOptions(format=fmt.value if fmt else None, obs_layout=obs_layout.value, flatten=flatten,
                                    output=output.value, value_output=value_output,
                                    network=json.loads(network) if network else {})
            row = import_agent(Path(source), layout=layout, name=name, options=options)
    except json.JSONDecodeError as error:
        fail(f"--network is not JSON: {error}")
    except Refused as error:
        fail(str(error))
    typer.echo(f"imported {row['id']} ({row['source']['format']}); use it as --agent {row['id']}")


@agents_app.command("export")
def export_command(
    agent: Annotated[str, typer.Argument(help="Agent id <layout>/<name>.")],
    out: Annotated[Path, typer.Option(help="Where to write the ONNX file.")],
    fmt: Annotated[str, typer.Option("--format", help="Only onnx.")] = "onnx",
):
    """Export an agent to ONNX (input obs (N, 26, H, W) float32; outputs logits (N, 6) and value (N,))."""
    from core.agents.imports.export import export_agent

    if fmt != "onnx":
        fail(f"--format must be onnx, got {fmt!r}")
    try:
        export_agent(agent, out)
    except Refused as error:
        fail(str(error))
    typer.echo(f"wrote {out}")
