"""The ``batlab`` command line: layouts, games, training, attacks, defenses, benchmarks and the dashboard.

Options that set a config dataclass's fields (PPOConfig, AttackConfig, KickstartConfig, DefenseSpec, and the CLI's own
TrainRun and Compute) are generated from it by ``app.cli_config``: the field's docstring is the option's help.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from app.cli_agents import agents_app
from app.cli_config import ConfigOptions, config_command
from app.cli_config import fail as _fail
from app.cli_export import export_app
from core.attack.config import AttackConfig
from core.defense.config import BAT_RECIPES, DefenseSpec, KickstartConfig, bat_recipe
from core.errors import Refused
from core.training.config import PPOConfig

app = typer.Typer(help="batlab: environmental-state attacks and the BAT defense for Overcooked agents.",
                  no_args_is_help=True, add_completion=False)
layouts_app = typer.Typer(help="List, show, import and export kitchen layouts (built-in and your own).",
                          no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks (they measure and print).", no_args_is_help=True)
train_app = typer.Typer(help="Train agents: PPO self-play (sp) and Fictitious Co-Play (fcp).", no_args_is_help=True)
app.add_typer(layouts_app, name="layouts")
app.add_typer(bench_app, name="bench")
reproduce_app = typer.Typer(help="Reproduce the paper's results from an experiment spec (--spec; Table I: `defense`).")
app.add_typer(reproduce_app, name="reproduce")
app.add_typer(train_app, name="train")
app.add_typer(agents_app, name="agents")
app.add_typer(export_app, name="export")


@app.callback()
def main(allow_code: Annotated[bool, typer.Option(
        "--allow-code", help="Let this command load imported Python policies, which runs their code.")] = False):
    """batlab: environmental-state attacks and the BAT defense for Overcooked agents."""
    if allow_code:
        import os

        from core.agents.registry import ALLOW_CODE_ENV

        os.environ[ALLOW_CODE_ENV] = "1"


def _layout(name: str):
    from core.sim.layouts import load_layout

    try:
        return load_layout(name)
    except ValueError as error:
        _fail(str(error))


@dataclass
class Compute:
    """Where a command computes."""

    device: str = "cpu"
    """torch device, e.g. cpu or cuda."""
    threads: int | None = None
    """torch CPU threads (default: chosen for this machine by core.agents.fast_path, 1 on 2 cores)."""

    def validate(self) -> None:
        import torch

        if self.threads is not None and self.threads < 1:
            raise Refused(f"threads must be at least 1, got {self.threads}")
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise Refused(f"device {self.device!r} requested but CUDA is not available")

    def apply(self) -> None:
        """Use this many torch CPU threads from now on (None: the machine's fast path)."""
        from core.agents.fast_path import apply_threads

        apply_threads(self.threads)


@dataclass
class TrainRun:
    """What `train sp` and `train fcp` set around their PPOConfig: the kitchen, the folders, the final evaluation."""

    layout: str = "coordination_ring"
    """Layout name."""
    threads: int = 2
    """torch CPU threads."""
    resume: bool = False
    """Continue the run in its run directory."""
    run_dir: Path | None = None
    """Run directory (default runs/<layout>/<algo>-s<seed>)."""
    out: Path | None = None
    """Checkpoint root to write to (default: checkpoints/)."""
    eval_games: int = 100
    """Games of the final evaluation."""
    eval_steps: int = 800
    """Steps per game of the final evaluation."""

    def validate(self) -> None:
        from core.sim.layouts import load_layout

        load_layout(self.layout)
        for name in ("threads", "eval_games", "eval_steps"):
            if getattr(self, name) < 1:
                raise Refused(f"{name} must be at least 1, got {getattr(self, name)}")


COMPUTE = ConfigOptions(Compute, panel=False)
TRAIN = {
    "config": ConfigOptions(
        PPOConfig, aliases={"total_steps": "--steps", "learning_rate": "--lr", "ent_coef_start": "--ent-start",
                            "ent_coef_end": "--ent-end"},
        bounds={"ent_coef_start": (0.0, None), "ent_coef_end": (0.0, None), "shaping_horizon": (1, None)}),
    "run": ConfigOptions(TrainRun, panel=False),
}
"""The options `train sp` and `train fcp` share: every PPOConfig field (today's shorter names kept) and a TrainRun."""
ATTACK_ALIASES = {"eval_games": "--games", "eval_steps": "--steps"}
STRONGEST_OPTIONS = ("budget", "k", "trajectories", "trajectory_steps", "eval_games", "eval_steps", "seed",
                     "strongest_pool", "strongest_prior", "strongest_screen", "strongest_games",
                     "strongest_early_games", "strongest_beam", "strongest_first_steps", "strongest_keep")
"""The settings the strongest attack's commands take."""
DEFENSE = ConfigOptions(
    DefenseSpec, arguments=("method",), exclude=("attack",), nested={
        "kickstart": ConfigOptions(KickstartConfig, prefix="kickstart-", aliases={
            "temperature": "--temperature", "alpha": "--alpha", "beta": "--beta", "epochs": "--epochs",
            "learning_rate": "--kickstart-lr"}),
        "ppo": ConfigOptions(PPOConfig, include=("bf16",), partial=True),
    })
"""`defend`'s DefenseSpec: its kick-start settings prefixed (the paper's names kept), PPO's bf16 as an override."""


@layouts_app.command("list")
def layouts_list(as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False):
    """List the built-in layouts, then your own (imported or drawn), with their size and provenance."""
    from core.sim.layouts import PAPER_LAYOUTS, describe_layout, layout_names, load_layout

    rows = []
    for name in layout_names():
        layout = load_layout(name)
        rows.append({
            "name": name, "width": layout.width, "height": layout.height, "paper": name in PAPER_LAYOUTS,
            "pots": len(layout.pots), "reachable_counters": len(layout.reachable_counters),
            "provenance": describe_layout(name),
        })
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    typer.echo(f"{'layout':<26} {'size':>5} {'pots':>4} {'counters':>8}  provenance")
    for r in rows:
        typer.echo(f"{r['name']:<26} {r['width']}x{r['height']:<3} {r['pots']:>4} {r['reachable_counters']:>8}  "
                   f"{r['provenance']}")


@layouts_app.command("show")
def layouts_show(
    name: Annotated[str, typer.Argument(help="Layout name (see `batlab layouts list`).")],
    units: Annotated[bool, typer.Option(help="Also list every feasible unit perturbation.")] = False,
):
    """Print a layout's grid, its start state and its feasible unit perturbations."""
    from core.sim.layouts import describe_layout
    from core.sim.perturb import enumerate_unit_perturbations
    from core.sim.render import render_text
    from core.sim.state import initial_state

    layout = _layout(name)
    typer.echo(f"{layout.name}: {layout.width}x{layout.height}, {describe_layout(layout.name)}")
    typer.echo("grid:")
    for row in layout.rows:
        typer.echo(f"  |{row}|")
    typer.echo("start state:")
    typer.echo(render_text(layout, initial_state(layout), legend=True))
    feasible = enumerate_unit_perturbations(layout)
    typer.echo(f"reachable counters: {len(layout.reachable_counters)} of {len(layout.counters)}; "
               f"pots: {len(layout.pots)}; feasible unit perturbations: {len(feasible)}")
    if units:
        for unit in feasible:
            typer.echo("  " + json.dumps(unit.to_dict()))


@layouts_app.command("import")
def layouts_import(
    file: Annotated[Path, typer.Argument(help="An overcooked_ai .layout file.")],
    name: Annotated[str | None, typer.Option(help="Name of the new kitchen ([a-z0-9_]+; default: the file's stem).")]
    = None,
):
    """Import an overcooked_ai .layout file as your kitchen (saved under $BATLAB_HOME/layouts); usable at once."""
    from core.paths import user_layouts_root
    from core.sim.layouts import import_layout_file, read_user_sidecar

    try:
        layout = import_layout_file(file, name=name, made_by="cli")
    except ValueError as error:
        _fail(str(error))
    ignored = (read_user_sidecar(layout.name) or {}).get("ignored_keys") or []
    typer.echo(f"imported {layout.name}: {layout.width}x{layout.height}"
               f"{', with its own start state' if layout.start_state else ''} -> {user_layouts_root()}")
    if ignored:
        typer.echo(f"ignored keys (they do not apply to batlab's game): {', '.join(ignored)}")


@layouts_app.command("export")
def layouts_export(
    name: Annotated[str, typer.Argument(help="Layout name (see `batlab layouts list`).")],
    out: Annotated[Path | None, typer.Option(help="File to write (default: print to stdout).")] = None,
):
    """Write a layout as an overcooked_ai .layout file (its loader reads it, with old dynamics)."""
    from core.sim.layout_files import layout_to_file

    text = layout_to_file(_layout(name))
    if out is None:
        typer.echo(text, nl=False)
        return
    out.write_text(text, encoding="utf-8")
    typer.echo(f"wrote {out}")


class Policy(str, Enum):
    random = "random"
    scripted = "scripted"


@app.command()
def play(
    layout_name: Annotated[str, typer.Option("--layout", help="Layout name.")] = "coordination_ring",
    policy: Annotated[Policy, typer.Option(help="Who plays both chefs.")] = Policy.scripted,
    steps: Annotated[int, typer.Option(min=1, help="Number of steps to play.")] = 100,
    every: Annotated[int, typer.Option(min=1, help="Print a frame every N steps.")] = 10,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    epsilon: Annotated[float, typer.Option(min=0.0, max=1.0, help="Random-action rate of the scripted pair.")] = 0.0,
    horizon: Annotated[int, typer.Option(min=1, help="Episode horizon (affects the urgency channel only).")] = 400,
    perturb: Annotated[Path | None, typer.Option(help="JSON file with unit perturbations of the start state.")] = None,
    save_trajectory: Annotated[Path | None, typer.Option(
        help="Also write the game to this .json file as an overcooked_ai trajectory (its StateVisualizer and "
             "AgentEvaluator read it; the dashboard imports it).")] = None,
):
    """Play one game with a random or scripted chef pair and print ASCII frames."""
    from core.agents.policy import RandomPolicy
    from core.agents.rollout import rollout
    from core.agents.scripted import ScriptedPair
    from core.sim.perturb import apply_perturbations, units_from_json
    from core.sim.render import render_text
    from core.sim.state import initial_state

    if save_trajectory is not None and save_trajectory.suffix.lower() != ".json":
        _fail(f"--save-trajectory writes overcooked_ai's trajectory JSON: the file must end in .json, got "
              f"{save_trajectory}")
    layout = _layout(layout_name)
    state = initial_state(layout)
    if perturb is not None:
        try:
            units = units_from_json(perturb.read_text())
            state = apply_perturbations(layout, state, units)
        except (OSError, ValueError) as error:
            _fail(f"{perturb}: {error}")
        typer.echo(f"applied {len(units)} unit perturbation(s): " + "; ".join(str(u) for u in units))
    chefs = ScriptedPair(layout, epsilon=epsilon, seed=seed) if policy is Policy.scripted else RandomPolicy(seed)
    score = 0
    played: dict[str, list] = {"states": [], "actions": [], "rewards": []}

    def add_score(_t, before, _obs, actions, sparse, _shaped) -> None:
        nonlocal score
        score += int(sparse.sum())
        if save_trajectory is not None:
            played["states"].append(before)
            played["actions"].append(actions[0].tolist())
            played["rewards"].append(int(sparse.sum()))

    typer.echo(render_text(layout, state, legend=True))
    for start in range(0, steps, every):  # a frame every `every` steps and after the last
        state = rollout(layout, chefs, state, steps=min(every, steps - start), horizon=horizon, hook=add_score)
        typer.echo(f"\n--- step {min(start + every, steps)}, team score {score}")
        typer.echo(render_text(layout, state))
    typer.echo(f"\nfinal team score after {steps} steps: {score}")
    if save_trajectory is not None:
        _write_trajectory(save_trajectory, layout, played, state, horizon=horizon,
                          metadata={"source": "batlab play", "policy": policy.value, "seed": seed, "epsilon": epsilon})


def _write_trajectory(path: Path, layout, played: dict[str, list], final, *, horizon: int, metadata: dict) -> None:
    """Write one played game as overcooked_ai trajectory JSON (core.sim.trajectory_files)."""
    from core.sim.trajectory_files import trajectory_to_overcooked

    document = trajectory_to_overcooked(layout, [*played["states"], final], played["actions"], played["rewards"],
                                        metadata=metadata, horizon=horizon)
    try:
        path.write_text(json.dumps(document))
    except OSError as error:
        _fail(f"{path}: {error}")
    typer.echo(f"wrote the game as an overcooked_ai trajectory to {path}")


@bench_app.command("sim")
@config_command(compute=COMPUTE)
def bench_sim(
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    seconds: Annotated[float, typer.Option(min=0.1, help="Seconds per measurement.")] = 2.0,
    layouts: Annotated[list[str] | None, typer.Option("--layout", help="Layouts (repeatable).")] = None,
    batches: Annotated[list[int] | None, typer.Option("--batch", help="Batch sizes (repeatable).")] = None,
    reference: Annotated[bool, typer.Option(help="Also measure overcooked_ai and JaxMARL where installed.")] = True,
    *,
    compute: Compute,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report to this file.")] = None,
    reference_python: Annotated[str | None, typer.Option(
        help="An interpreter with jax and jaxmarl to measure JaxMARL with (default: BATLAB_REFERENCE_PYTHON, or this "
             "one if it has jaxmarl).")] = None,
):
    """Measure env-steps/s with observations (ours at several batch sizes, and the references' beside them)."""
    from core.sim.bench import DEFAULT_BATCHES, DEFAULT_LAYOUTS, format_report, run_benchmark

    for name in layouts or ():
        _layout(name)
    if any(b < 1 for b in batches or ()):
        _fail("batch sizes must be at least 1")
    compute.apply()
    report = run_benchmark(
        layouts=tuple(layouts or DEFAULT_LAYOUTS), batches=tuple(batches or DEFAULT_BATCHES),
        seconds=seconds, reference=reference, device=compute.device, reference_interpreter=reference_python,
    )
    _emit(report, format_report(report), as_json, output)


def _check_device(device: str) -> None:
    try:
        Compute(device=device).validate()
    except ValueError as error:
        _fail(str(error))


def _emit(report: dict, text: str, as_json: bool, output: Path | None) -> None:
    dumped = json.dumps(report, indent=2)
    if output is not None:
        output.write_text(dumped + "\n")
    typer.echo(dumped if as_json else text)


@bench_app.command("serve")
def bench_serve_command(
    agent: Annotated[str, typer.Option(help="A shipped agent.")] = "coordination_ring/sp-s0",
    games: Annotated[int, typer.Option(help="Games per evaluation.")] = 32,
    steps: Annotated[int, typer.Option(help="Steps per game.")] = 400,
    runs: Annotated[int, typer.Option(help="Timed evaluations (and cached attack calls).")] = 10,
    clients: Annotated[int, typer.Option(help="Concurrent GET clients.")] = 50,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report here.")] = None,
):
    """Dashboard latency over HTTP: evaluating a scenario, the attack heatmap cold and cached, GETs under load, a
    human-play tick over the WebSocket, exporting a game as MP4 and GIF."""
    from app.bench import bench_serve, format_serve

    if min(games, steps, runs, clients) < 1:
        _fail("games, steps, runs and clients must be at least 1")
    try:
        report = bench_serve(agent=agent, games=games, steps=steps, runs=runs, clients=clients)
    except (ValueError, LookupError) as error:
        _fail(str(error))
    _emit(report, format_serve(report), as_json, output)


@bench_app.command("load")
def bench_load_command(
    viewers: Annotated[int, typer.Option(min=1, max=200, help="Simulated viewers, each from its own address.")] = 20,
    seconds: Annotated[float, typer.Option(min=1, max=3600, help="How long the room stays.")] = 120.0,
    agent: Annotated[str, typer.Option(help="The shipped agent the viewers evaluate.")] = "coordination_ring/sp-s0",
    games: Annotated[int, typer.Option(min=1, help="Games per evaluation.")] = 32,
    steps: Annotated[int, typer.Option(min=1, help="Steps per game.")] = 400,
    eval_every: Annotated[float, typer.Option(min=0.5, help="Seconds between one viewer's evaluations.")] = 10.0,
    scene: Annotated[bool, typer.Option(help="Also hold a viser scene connection per viewer.")] = True,
    fuzz: Annotated[int, typer.Option(min=0, help="Hostile uploads sent afterwards (0: none).")] = 200,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report here.")] = None,
):
    """A room of viewers against batlab serve on loopback: GET and evaluation latencies, queue wait, busy answers,
    5xx and lost requests; then hostile uploads, counted (docs/reliability.md)."""
    from app.bench_load import bench_load, format_load

    report = bench_load(viewers=viewers, seconds=seconds, agent=agent, games=games, steps=steps,
                        eval_every_s=eval_every, scene=scene, fuzz=fuzz)
    _emit(report, format_load(report), as_json, output)


@bench_app.command("heatmap")
def bench_heatmap_command(
    agent: Annotated[str, typer.Option(help="A shipped agent.")] = "coordination_ring/sp-s0",
    reference: Annotated[bool, typer.Option(
        "--reference/--no-reference", help="Also time the 100 x 800 reference true drops (about a minute).")] = True,
    threads: Annotated[int, typer.Option(min=1, help="torch CPU threads.")] = 2,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report here.")] = None,
):
    """The dashboard heatmap's values: J cold, J_exact cold, the fast true drops cold and cached, and the 100 x 800
    reference true drops, in one run."""
    import torch

    from app.bench import bench_heatmap, format_heatmap

    torch.set_num_threads(threads)
    try:
        report = bench_heatmap(agent=agent, reference=reference)
    except (ValueError, LookupError) as error:
        _fail(str(error))
    _emit(report, format_heatmap(report), as_json, output)


@bench_app.command("train")
@config_command(ppo=ConfigOptions(PPOConfig, include=("device",), partial=True, panel=False))
def bench_train_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    layout_name: Annotated[str, typer.Option("--layout", help="Layout name.")] = "coordination_ring",
    updates: Annotated[int, typer.Option(min=1, help="Timed PPO updates (3,200 env steps each).")] = 8,
    warmup: Annotated[int, typer.Option(min=0, help="Untimed updates first.")] = 2,
    *,
    ppo: dict,
    bf16: Annotated[bool | None, typer.Option(
        "--bf16/--no-bf16", help="bfloat16 autocast (default: where the CPU has native bf16, core.agents.fast_path)",
        show_default=False)] = None,
    threads: Annotated[int | None, typer.Option(
        min=1, help="torch CPU threads per trainer (default: chosen for this machine, 1 on 2 cores).",
        show_default=False)] = None,
    jobs: Annotated[int, typer.Option(
        min=1, help="Trainers at once, in separate processes: the total throughput of several runs.")] = 1,
    radial: Annotated[bool, typer.Option(
        "--radial", help="Time RADIAL-PPO's update (PPO plus the interval-bound loss, at epsilon 1/255).")] = False,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report to this file.")] = None,
):
    """Measure end-to-end PPO env-steps/s (rollout + update) with the paper network."""
    import torch

    from core.agents.fast_path import fast_path
    from core.training.bench import bench_train, bench_train_jobs, format_train

    _layout(layout_name)
    _check_device(ppo["device"])
    path = fast_path()
    bf16_reason = path.bf16_reason if bf16 is None else ("--bf16" if bf16 else "--no-bf16")
    threads_reason = path.threads_reason if threads is None else "--threads"
    bf16 = path.bf16 if bf16 is None else bf16
    threads = path.threads if threads is None else threads
    typer.echo(f"{'bf16 autocast' if bf16 else 'float32'} ({bf16_reason}); {threads} torch thread(s) per trainer "
               f"({threads_reason})", err=True)
    options = {"updates": updates, "warmup": warmup, "bf16": bf16, **ppo}
    if radial:
        from core.defense.ibp import RADIAL_EPS_MAX, radial_loss_hook

        options["loss_hook"] = radial_loss_hook(fixed_eps=RADIAL_EPS_MAX)
    if jobs > 1:
        report = bench_train_jobs(layout_name, jobs=jobs, threads=threads, **options)
    else:
        torch.set_num_threads(threads)
        report = bench_train(layout_name, **options)
    report["fast_path"] = {"bf16": bf16, "bf16_reason": bf16_reason, "threads": threads,
                           "threads_reason": threads_reason, "capability": path.capability}
    _emit(report, format_train(report), as_json, output)


@bench_app.command("time-to-agent")
def bench_time_to_agent_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    layout_name: Annotated[str, typer.Option("--layout", help="Layout name.")] = "coordination_ring",
    recipes: Annotated[str, typer.Option(help="Comma-separated recipes to train, one after the other.")] = "fast,shipped",
    seed: Annotated[int, typer.Option(min=0, help="Seed of every run.")] = 0,
    max_steps: Annotated[int | None, typer.Option(min=1, help="Env steps per run at most (default: each recipe's).")] = None,
    max_seconds: Annotated[float, typer.Option(min=1, help="Training seconds per run at most.")] = 300.0,
    thresholds: Annotated[str | None, typer.Option(help=(
        "Comma-separated in-training scores (per training episode) to time; default 50,100,150 and the paper's "
        "Extra-SP score scaled to a training episode (171 on coordination_ring)."))] = None,
    probe: Annotated[bool, typer.Option(help="Evaluate with the protocol at the first update past each threshold.")] = True,
    eval_games: Annotated[int, typer.Option(min=1, help="Games of each protocol evaluation.")] = 100,
    eval_steps: Annotated[int, typer.Option(min=1, help="Steps per game of each protocol evaluation.")] = 800,
    ppo: Annotated[str, typer.Option(help='PPO settings over every recipe, as JSON (e.g. \'{"horizon": 100}\').')] = "{}",
    threads: Annotated[int, typer.Option(min=1, help="torch CPU threads.")] = 2,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report to this file.")] = None,
    figure: Annotated[Path | None, typer.Option(
        help="Also write the learning curves as plotly HTML here (plotly.min.js beside it).")] = None,
):
    """Train the fast and the shipped self-play recipes side by side: score against steps and seconds, when each
    threshold is first passed, the final protocol score."""
    import torch

    from core.training.time_to_agent import bench_time_to_agent, curve_figure, format_time_to_agent

    _layout(layout_name)
    try:
        settings = json.loads(ppo)
        levels = None if thresholds is None else tuple(float(t) for t in thresholds.split(",") if t.strip())
    except ValueError as error:
        _fail(f"--ppo must be a JSON object and --thresholds numbers: {error}")
    if not isinstance(settings, dict):
        _fail("--ppo must be a JSON object")
    torch.set_num_threads(threads)

    def show(point: dict) -> None:
        if not as_json and point["update"] % 10 == 0:
            typer.echo(f"  {point['recipe']}: update {point['update']}, {point['steps']:,} steps, "
                       f"{point['seconds']:.0f} s, score {point['score']}", err=True)

    try:
        report = bench_time_to_agent(layout_name, recipes=[r.strip() for r in recipes.split(",") if r.strip()],
                                     seed=seed, max_steps=max_steps, max_seconds=max_seconds, thresholds=levels,
                                     probe=probe, eval_games=eval_games, eval_steps=eval_steps, settings=settings,
                                     progress=show)
    except ValueError as error:
        _fail(str(error))
    if figure is not None:
        curve_figure([report]).write_html(figure, include_plotlyjs="directory")
    _emit(report, format_time_to_agent(report), as_json, output)


@bench_app.command("eval")
@config_command(compute=COMPUTE)
def bench_eval_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    agent: Annotated[str | None, typer.Option(help="Agent id; default coordination_ring/sp-s0.")] = None,
    layout_name: Annotated[str | None, typer.Option(
        "--layout", help="Time a fresh network on this layout instead of an agent.")] = None,
    games: Annotated[int, typer.Option(min=1, help="Games per cell.")] = 100,
    steps: Annotated[int, typer.Option(min=1, help="Steps per game.")] = 800,
    repeats: Annotated[int, typer.Option(min=1, help="Timed repetitions.")] = 3,
    *,
    compute: Compute,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report to this file.")] = None,
):
    """Measure the seconds of one evaluation cell (default 100 games x 800 steps)."""
    from core.training.bench import bench_eval, format_eval

    if agent is not None and layout_name is not None:
        _fail("give --agent or --layout, not both")
    if layout_name is not None:
        _layout(layout_name)
    elif agent is None:
        agent = "coordination_ring/sp-s0"
    compute.apply()
    try:
        report = bench_eval(agent, layout_name=layout_name, games=games, steps=steps, repeats=repeats,
                            device=compute.device)
    except (KeyError, ValueError, FileNotFoundError) as error:
        _fail(str(error))
    _emit(report, format_eval(report), as_json, output)


@bench_app.command("attack")
@config_command(config=ConfigOptions(AttackConfig, aliases=ATTACK_ALIASES, include=(
    "budget", "k", "trajectories", "trajectory_steps", "p_freq", "eval_games", "eval_steps", "seed")), compute=COMPUTE)
def bench_attack_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    agent: Annotated[str, typer.Option(help="Agent id.")] = "coordination_ring/sp-s0",
    *,
    config: AttackConfig,
    evaluate_states: Annotated[bool, typer.Option("--evaluate/--no-evaluate", help="Also time the evaluation.")] = True,
    compute: Compute,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report to this file.")] = None,
):
    """Measure the seconds to score every unit perturbation of an agent and to evaluate its 10 adversarial states."""
    from core.attack.bench import bench_attack, format_attack

    compute.apply()
    try:
        report = bench_attack(agent, config, evaluate_states=evaluate_states, device=compute.device)
    except ValueError as error:
        _fail(str(error))
    _emit(report, format_attack(report), as_json, output)


@bench_app.command("strongest")
@config_command(config=ConfigOptions(AttackConfig, aliases=ATTACK_ALIASES, include=STRONGEST_OPTIONS),
                compute=COMPUTE)
def bench_strongest_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    agents: Annotated[list[str] | None, typer.Option(
        "--agent", help="Agent ids (repeatable); default coordination_ring/sp-s0 (add matrix/sp-s0 for the 9x7).")]
        = None,
    search: Annotated[bool, typer.Option("--search/--no-search", help="Time the search attack beside it.")] = True,
    evaluate_states: Annotated[bool, typer.Option(
        "--evaluate/--no-evaluate", help="Evaluate each method's states with the protocol (timed apart).")] = True,
    *,
    config: AttackConfig,
    compute: Compute,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report to this file.")] = None,
):
    """The strongest attack beside the search attack: each one's seconds and the score its states leave."""
    from core.attack.bench import bench_strongest, format_strongest

    compute.apply()
    reports = []
    try:
        config.validate()
        for agent in agents or ["coordination_ring/sp-s0"]:
            reports.append(bench_strongest(agent, config, with_search=search, evaluate_states=evaluate_states,
                                           device=compute.device))
    except ValueError as error:
        _fail(str(error))
    report = reports[0] if len(reports) == 1 else {"benchmark": "strongest", "agents": reports}
    _emit(report, "\n".join(format_strongest(r) for r in reports), as_json, output)


@bench_app.command("bat")
def bench_bat_command(
    agent: Annotated[str, typer.Option(help="The agent BAT defends.")] = "coordination_ring/sp-s0",
    epochs: Annotated[int, typer.Option(min=1, help="Kick-start epochs timed per path and repeat.")] = 2,
    repeats: Annotated[int, typer.Option(min=1, help="Times the old and new kick-start paths alternate.")] = 2,
    updates: Annotated[int, typer.Option(min=1, help="Timed fine-tune PPO updates.")] = 4,
    warmup: Annotated[int, typer.Option(min=0, help="Untimed fine-tune updates first.")] = 1,
    threads: Annotated[int, typer.Option(min=1, help="torch CPU threads (a dashboard job's: 1).")] = 1,
    trajectory_steps: Annotated[int, typer.Option(
        min=1, help="Steps of the recorded trajectories (the perturbed set's and the kick-start's).")] = 800,
    eval_steps: Annotated[int, typer.Option(min=1, help="Steps per game of the final evaluation.")] = 800,
    max_epochs: Annotated[int | None, typer.Option(
        min=1, help="The most epochs of the fast recipe's kick-start (default: the recipe's).")] = None,
    measure_job: Annotated[bool, typer.Option(
        "--measure-job", help="Also run the fast recipe's whole BAT job and time it.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    output: Annotated[Path | None, typer.Option(help="Also write the JSON report to this file.")] = None,
):
    """Time BAT's kick-start (before and after issue 26, side by side) and fine-tune, and each recipe's job."""
    import torch

    from core.defense.bench import bench_bat, format_bat

    torch.set_num_threads(threads)
    try:
        report = bench_bat(agent, epochs=epochs, repeats=repeats, updates=updates, warmup=warmup,
                           trajectory_steps=trajectory_steps, eval_steps=eval_steps, max_epochs=max_epochs,
                           measure_job=measure_job)
    except ValueError as error:
        _fail(str(error))
    _emit(report, format_bat(report), as_json, output)


def _report(record) -> None:
    """One progress line per PPO update: a bar, steps, speed, ETA, the mean score of the last finished episodes."""
    done, total = record["global_step"], record.get("total_steps") or record["global_step"]
    fraction = min(1.0, done / max(total, 1))
    bar = "#" * round(20 * fraction) + "." * (20 - round(20 * fraction))
    speed = record["perf/steps_per_s"]
    eta = (total - done) / speed if speed > 0 else 0.0
    typer.echo(
        f"[{bar}] {100 * fraction:5.1f}%  update {record['update']:>5}  steps {done:>10,}  "
        f"score {record['charts/episode_score']:7.1f}  {speed:8,.0f} steps/s  ETA {eta / 60:5.1f} min  "
        f"entropy {record['losses/entropy']:.3f}"
    )


def _train(trainer, config: PPOConfig, run: TrainRun, **trainer_options) -> None:
    """What `train sp` and `train fcp` share: the device check, the run with progress lines, the errors."""
    import torch

    from core.agents.checkpoint import CHECKPOINT_ROOT
    from core.training.ppo import TrainingCollapsed

    _check_device(config.device)
    torch.set_num_threads(run.threads)
    try:
        weights = trainer(run.layout, config=config, resume=run.resume, run_dir=run.run_dir,
                          out_dir=run.out or CHECKPOINT_ROOT, progress=_report, eval_games=run.eval_games,
                          eval_steps=run.eval_steps, **trainer_options)
    except (ValueError, TrainingCollapsed) as error:
        _fail(str(error))
    typer.echo(f"wrote {weights}")


def _with_recipe(ctx: typer.Context, config: PPOConfig, recipe: str) -> PPOConfig:
    """``config`` as recipe ``recipe`` with the PPO options given on the command line over it."""
    from core.training.config import recipe_config

    def given_here(name: str) -> bool:  # by name: typer brings its own copy of click's ParameterSource
        source = ctx.get_parameter_source(f"config__{name}")
        return source is not None and source.name in ("COMMANDLINE", "ENVIRONMENT")

    given = {f.name: getattr(config, f.name) for f in fields(PPOConfig) if given_here(f.name)}
    try:
        return recipe_config(recipe, **given)
    except ValueError as error:
        _fail(str(error))


@train_app.command("sp")
@config_command(**TRAIN)
def train_sp(
    ctx: typer.Context,
    *,
    config: PPOConfig,
    run: TrainRun,
    recipe: Annotated[str, typer.Option(help=(
        "Named recipe (core.training.config.RECIPES): shipped (the shipped agents', the PPO defaults) or fast (342 on "
        "coordination_ring in the fewest steps we found); PPO options given here override it."))] = "shipped",
) -> None:
    """Train a PPO self-play agent: checkpoints/<layout>/sp-s<seed> (+ its -init and -mid partner checkpoints)."""
    from core.training.selfplay import train_selfplay

    _train(train_selfplay, _with_recipe(ctx, config, recipe), run)


@train_app.command("fcp")
@config_command(**TRAIN)
def train_fcp_command(
    partners: Annotated[str, typer.Option(help="Comma-separated SP agent ids, e.g. cross/sp-s0,cross/sp-s1.")],
    *,
    config: PPOConfig,
    run: TrainRun,
    partner_root: Annotated[Path | None, typer.Option(help="Where the partners live (default: checkpoints/).")] = None,
    self_play_share: Annotated[float, typer.Option(
        help="Share of games the learner plays on both chefs (0 = pure FCP; a batlab variant, see fcp.py).")] = 0.0,
    self_play_share_start: Annotated[float | None, typer.Option(
        help="The share at step 0, falling linearly to --self-play-share (default: constant).")] = None,
    self_play_share_horizon: Annotated[int | None, typer.Option(
        help="Env steps over which the share falls (default: the shaping horizon).")] = None,
):
    """Train an FCP agent against SP partners (each brings its init, mid and final checkpoints)."""
    from core.agents.checkpoint import CHECKPOINT_ROOT
    from core.training.fcp import train_fcp

    partner_list = [p.strip() for p in partners.split(",") if p.strip()]
    if not partner_list:
        _fail("--partners needs at least one SP agent id")
    _train(
        train_fcp, config, run, partners=partner_list, checkpoint_root=partner_root or run.out or CHECKPOINT_ROOT,
        self_play_share=self_play_share, self_play_share_start=self_play_share_start,
        self_play_share_horizon=self_play_share_horizon,
    )


@app.command()
@config_command(compute=ConfigOptions(Compute, include=("device",), panel=False))
def evaluate(
    agent: Annotated[str, typer.Option(help="Agent id <layout>/<algo>-s<seed> (see `batlab agents`).")],
    perturb: Annotated[Path | None, typer.Option(help="JSON file of unit perturbations of the start state.")] = None,
    states: Annotated[Path | None, typer.Option(
        help="An attack document (attack.json of `batlab attack`): evaluate from each of its start states.")] = None,
    method: Annotated[str | None, typer.Option(help="With --states: only this method's states.")] = None,
    games: Annotated[int, typer.Option(min=1, help="Games per start state.")] = 100,
    steps: Annotated[int, typer.Option(min=1, help="Steps per game.")] = 800,
    greedy: Annotated[bool, typer.Option(help="Argmax actions instead of sampling.")] = False,
    seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
    partner: Annotated[str | None, typer.Option(
        help="Cross-play: this agent plays the other chef (the agent: chef 0 in even games, chef 1 in odd).")] = None,
    *,
    compute: Compute,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
):
    """Evaluate an agent (mean +- standard error of the team score over all games of all start states), in self-play
    or with --partner in cross-play."""
    from core.agents.registry import load_agent
    from core.attack.engine import states_from_document
    from core.eval import evaluate as run_evaluation
    from core.sim.perturb import apply_perturbations, units_from_json
    from core.sim.state import initial_state

    if perturb is not None and states is not None:
        _fail("give --perturb or --states, not both")
    if method is not None and states is None:
        _fail("--method needs --states")
    device = compute.device
    try:
        model, meta = load_agent(agent, device=device)
        partner_model, partner_meta = load_agent(partner, device=device) if partner is not None else (None, meta)
    except ValueError as error:
        _fail(str(error))
    if partner_meta["layout"] != meta["layout"]:
        _fail(f"the partner {partner} plays {partner_meta['layout']!r}, the agent {agent} plays {meta['layout']!r}")
    layout = _layout(meta["layout"])
    starts = [initial_state(layout, device=device)]
    if perturb is not None:
        try:
            starts = [apply_perturbations(layout, starts[0], units_from_json(perturb.read_text()))]
        except (OSError, ValueError) as error:
            _fail(f"{perturb}: {error}")
    if states is not None:
        try:
            document = json.loads(states.read_text())
            starts = [s.to(device) for s in states_from_document(document, layout, method)]
        except (OSError, ValueError, KeyError, TypeError) as error:
            _fail(f"{states}: {error}")
    result = run_evaluation(model, layout, games=games, steps=steps, start_states=starts, greedy=greedy, seed=seed,
                            device=device, partner=partner_model)
    payload = {"agent": agent, "partner": partner, **{k: v for k, v in result.to_dict().items() if k != "scores"}}
    if as_json:
        typer.echo(json.dumps(payload, indent=2))
    else:
        mode = f" with partner {partner}" if partner is not None else ""
        typer.echo(f"{agent}{mode}: {result.mean:.1f} +- {result.se:.1f} over {len(starts)} start state(s) x {games}"
                   f" games x {steps} steps")


@app.command()
@config_command(config=ConfigOptions(AttackConfig, aliases=ATTACK_ALIASES), compute=COMPUTE)
def attack(
    agent: Annotated[str, typer.Option(help="Agent id <layout>/<algo>-s<seed> (see `batlab agents`).")],
    out: Annotated[Path, typer.Option(help="Output folder: attack.json, units.csv, heatmap.html.")],
    layout_name: Annotated[str | None, typer.Option(
        "--layout", help="Refuse unless the agent plays this layout.")] = None,
    method: Annotated[list[str], typer.Option(
        help="first-order, random, random-f, transfer, search, exact, strongest or all (repeatable).")] = ["first-order"],  # noqa: B006
    *,
    config: AttackConfig,
    ground_truth: Annotated[bool, typer.Option(
        "--ground-truth", help="Also simulate the true score drop of every unit and Spearman(J, drop).")] = False,
    evaluate_states: Annotated[bool, typer.Option(
        "--evaluate/--no-evaluate", help="Evaluate every produced state with the protocol.")] = True,
    compute: Compute,
):
    """Attack an agent's start state: every unit's J, the adversarial states of each method, their scores."""
    from core.attack.engine import METHODS, run_attack
    from core.attack.report import summary_lines, write_outputs

    methods = list(METHODS) if "all" in method else list(dict.fromkeys(method))
    bad = [m for m in methods if m not in METHODS]
    if bad:
        _fail(f"unknown method(s) {bad}; choose from {list(METHODS) + ['all']}")
    if layout_name is not None:
        _layout(layout_name)
    compute.apply()
    try:
        document = run_attack(agent, config, methods=methods, layout_name=layout_name, with_ground_truth=ground_truth,
                              evaluate_states=evaluate_states, device=compute.device,
                              progress=lambda message: typer.echo(message, err=True))
    except ValueError as error:
        _fail(str(error))
    paths = write_outputs(document, _layout(document.layout), out)
    typer.echo("\n".join(summary_lines(document)))
    typer.echo("wrote " + ", ".join(str(p) for p in paths.values()))


@app.command("strongest-report")
@config_command(config=ConfigOptions(AttackConfig, aliases=ATTACK_ALIASES, include=STRONGEST_OPTIONS),
                compute=COMPUTE)
def strongest_report(
    agents: Annotated[list[str] | None, typer.Option(
        "--agent", help="Agents to attack (repeatable); default every agent with a Figure-4 document.")] = None,
    table_i: Annotated[bool, typer.Option(
        "--table-i", help="Also every agent with a Table-I row (defended agents and their parents).")] = False,
    documents: Annotated[Path | None, typer.Option(
        help="Folder of the strongest attack's documents (default docs/results/strongest).")] = None,
    out: Annotated[Path, typer.Option(help="The table to write.")] = Path("docs/results/strongest.md"),
    run: Annotated[bool, typer.Option(
        "--run/--no-run", help="Attack the agents without a current document (else only tabulate).")] = True,
    *,
    config: AttackConfig,
    compute: Compute,
):
    """The strongest attack on many agents (one document each, skipped when current: rerun to continue) and its
    table beside the first-order and search attacks (docs/results/strongest.md)."""
    from core.attack.results import ATTACK_DOCUMENTS
    from core.attack.strongest_report import STRONGEST_DOCUMENTS, attack_strongest, strongest_table, summary

    folder = documents or STRONGEST_DOCUMENTS
    figure_agents = sorted(p.parent.name.replace("__", "/", 1) for p in ATTACK_DOCUMENTS.glob("*/attack.json"))
    chosen = list(dict.fromkeys(agents or figure_agents))
    if table_i:
        from core.agents.registry import list_agents
        from core.defense.table import table_agents
        from core.sim.layouts import PAPER_LAYOUTS

        chosen += [a["id"] for a, _ in table_agents(sorted(list_agents(), key=lambda a: a["id"]), PAPER_LAYOUTS)
                   if a["id"] not in chosen]
    try:
        config.validate()
        compute.apply()
        for number, agent in enumerate(chosen if run else [], start=1):
            document, computed = attack_strongest(agent, folder, config, device=compute.device,
                                                  say=lambda message: typer.echo(f"  {message}", err=True))
            typer.echo(f"[{number}/{len(chosen)}] {'attacked' if computed else 'current '} {summary(document)}")
    except ValueError as error:
        _fail(str(error))
    command = "batlab strongest-report" + (" --table-i" if table_i else "")
    tabulated = sorted(a for a in chosen if a in figure_agents) or chosen
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(strongest_table(tabulated, strongest_documents=folder, command=command))
    typer.echo(f"wrote {out}")


@app.command("attack-report")
def attack_report(
    documents: Annotated[list[Path], typer.Argument(help="attack.json files written by `batlab attack`.")],
    out: Annotated[Path, typer.Option(
        help="Markdown file to write; the figure goes beside it (.html, plotly.min.js in the same folder).")]
        = Path("docs/results/attack.md"),
):
    """Tabulate attack documents (the paper's Figure 4) with each of the paper's claims checked per agent."""
    from core.attack.results import attack_figure, load_documents, markdown_report

    try:
        loaded = load_documents(documents)
    except ValueError as error:
        _fail(str(error))
    # Name the documents by their glob when they are every <folder>/*/<name> of one folder (the attack documents).
    parents = {(d.parent.parent, d.name) for d in documents}
    named = " ".join(str(d) for d in documents)
    if len(parents) == 1:
        root, name = parents.pop()
        if sorted(root.glob(f"*/{name}")) == sorted(documents):
            named = str(root / "*" / name)
    text = markdown_report(loaded, command=f"batlab attack-report {named} --out {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    attack_figure(loaded).write_html(out.with_suffix(".html"), include_plotlyjs="directory")
    typer.echo(text)
    typer.echo(f"wrote {out} and {out.with_suffix('.html')}")


@app.command("true-drops")
@config_command(config=ConfigOptions(AttackConfig, include=("trajectories", "trajectory_steps", "seed")),
                compute=COMPUTE)
def true_drops_command(
    agent: Annotated[str, typer.Option(help="Agent id <layout>/<algo>-s<seed> (see `batlab agents`).")],
    games: Annotated[int, typer.Option(min=1, help="Paired games from every start (the fast protocol: 16).")] = 16,
    steps: Annotated[int, typer.Option(min=1, help="Steps per game.")] = 800,
    exact: Annotated[bool, typer.Option("--exact/--no-exact", help="Also J_exact of every unit (5-30 s).")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the table as JSON.")] = False,
    *,
    config: AttackConfig,
    compute: Compute,
):
    """Every unit's fast true drop (paired games from every start, common random numbers) beside J (and J_exact),
    and how well they rank the units (Spearman): the dashboard's true-drop heatmap as a table."""
    from core.agents.registry import load_agent
    from core.attack.true_drops import drop_table, format_table

    compute.apply()
    try:
        model, meta = load_agent(agent, device=compute.device)
        table = drop_table(model, _layout(meta["layout"]), agent=agent, config=config, exact=exact, games=games,
                           steps=steps, device=compute.device, progress=lambda message: typer.echo(message, err=True))
    except ValueError as error:
        _fail(str(error))
    typer.echo(json.dumps(table, indent=1) if as_json else format_table(table))


@app.command("bat-ablation")
def bat_ablation_command(
    stage: Annotated[str, typer.Argument(help=(
        "kickstart (the 100-epoch kick-start, every epoch's best kept), finetune, kickstart-agent, snapshots, "
        "evaluate or table."))],
    layout_name: Annotated[str, typer.Option("--layout", help="Layout (table: comma-separated layouts).")],
    work: Annotated[Path, typer.Option(help="Work folder: resumable, a finished piece is read back.")]
        = Path("runs/bat-ablation"),
    steps: Annotated[int, typer.Option(min=1, help="finetune / snapshots: PPO fine-tuning steps.")] = 250_000,
    patience: Annotated[int | None, typer.Option(
        min=1, help="The kick-start stopped by this patience (default: all 100 epochs).")] = None,
    min_improvement: Annotated[float, typer.Option(help="The patience's relative improvement.")] = 0.0,
    snapshots: Annotated[bool, typer.Option(help="finetune: also keep the policy after every update.")] = False,
    fast_updates: Annotated[bool, typer.Option(
        help="finetune: the fast self-play recipe's update shape (64 games, 2 epochs, 8 minibatches, sparse conv).")]
        = False,
    seed: Annotated[int, typer.Option(min=0, help="finetune: the fine-tune's PPO seed.")] = 0,
    candidates: Annotated[list[str] | None, typer.Option(
        "--candidate", help="evaluate: <tag>/<layout> under the work folder, or shipped/<agent id> (repeatable).")]
        = None,
    methods: Annotated[str, typer.Option(help="evaluate: comma-separated attack methods.")] = "first-order",
    out: Annotated[Path | None, typer.Option(help="table: the JSON to write (default docs/results/bat-ablation.json).")]
        = None,
):
    """What BAT's parts buy: the kick-start alone and with 0.1M-1M fine-tuning steps, clean and under attack
    (docs/results/bat-ablation.md)."""
    from core.defense.ablation import TABLE, run_stage

    try:
        run_stage(stage, layout_name, work, steps=steps, patience=patience, min_improvement=min_improvement,
                  snapshots=snapshots, fast_updates=fast_updates, seed=seed, candidates=candidates or (), methods=methods.split(","), out=out or TABLE)
    except ValueError as error:
        _fail(str(error))


@app.command("true-drop-report")
def true_drop_report_command(
    documents: Annotated[list[Path] | None, typer.Argument(
        help="Attack documents with the 100 x 800 true drops (default docs/results/attacks/*/attack.json).")] = None,
    out: Annotated[Path, typer.Option(help="Markdown file to write.")] = Path("docs/results/true-drop.md"),
    work: Annotated[Path, typer.Option(
        help="One JSON per agent (an agent whose JSON exists is read, not measured again: the run resumes).")]
        = Path("docs/results/true-drop"),
    threads: Annotated[int, typer.Option(min=1, help="torch CPU threads.")] = 1,
):
    """J, J_exact and the fast true drop of every unit of each document's agent, Spearman between them and with
    the documents' 100 x 800 true drops (docs/results/true-drop.md)."""
    import torch

    from core.attack.results import ATTACK_DOCUMENTS, load_documents
    from core.attack.true_drops import markdown_report, report_rows
    from core.sim.bench import machine_info

    torch.set_num_threads(threads)
    paths = documents or sorted(ATTACK_DOCUMENTS.glob("*/attack.json"))
    try:
        rows = report_rows(load_documents(paths), work, say=lambda message: typer.echo(message, err=True))
    except ValueError as error:
        _fail(str(error))
    machine = machine_info()
    named = " ".join(str(p) for p in documents) if documents else ""
    text = markdown_report(rows, command=f"batlab true-drop-report {named + ' ' if named else ''}--out {out} "
                                         f"--work {work}",
                           machine=f"Measured on {machine['cpu']} ({machine['cores']} cores, {threads} torch "
                                   f"thread{'s' * (threads > 1)}), {machine['date']}.")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    typer.echo(text)
    typer.echo(f"wrote {out}")


@app.command("budget-curve")
@config_command(config=ConfigOptions(AttackConfig, aliases=ATTACK_ALIASES, exclude=("budget",)), compute=COMPUTE)
def budget_curve_command(
    agent: Annotated[str, typer.Option(help="Agent id <layout>/<algo>-s<seed> (see `batlab agents`).")],
    method: Annotated[list[str] | None, typer.Option(
        help="Methods to draw (repeatable; default: first-order, exact, strongest, random).")] = None,
    budgets: Annotated[str, typer.Option(help="Budgets epsilon: a range (0-5) or a list (0,1,3); 0 = no attack.")]
        = "0-5",
    exhaustive: Annotated[bool, typer.Option(
        "--exhaustive", help="Also the optimum over every set of units (tiny kitchens only).")] = False,
    out: Annotated[Path | None, typer.Option(help="Also write the curve as JSON, its figure (.html) and table (.md).")]
        = None,
    *,
    config: AttackConfig,
    compute: Compute,
):
    """Score against budget epsilon for each attack method on one agent (the paper's epsilon = 3 marked)."""
    from core.attack.budget import budget_curve_figure, parse_budgets, run_budget_curve

    compute.apply()
    try:
        curve = run_budget_curve(agent, config, budgets=parse_budgets(budgets), methods=method, exhaustive=exhaustive,
                                 device=compute.device,
                                 progress=lambda done, total, what: typer.echo(f"[{done}/{total}] {what}", err=True))
    except ValueError as error:
        _fail(str(error))
    typer.echo(curve.table())
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(curve.to_json(), indent=1) + "\n")
        budget_curve_figure(curve.to_json()).write_html(out.with_suffix(".html"), include_plotlyjs="directory")
        out.with_suffix(".md").write_text(curve.markdown() + "\n")
        typer.echo(f"wrote {out}, {out.with_suffix('.html')} and {out.with_suffix('.md')}")


ReproRayOpt = Annotated[str | None, typer.Option(help="Run on Ray: 'local' (a Ray started here), 'auto' (the cluster "
                                                      "this machine has joined) or a cluster address (default: "
                                                      "local process pool).")]
ReproWorkersOpt = Annotated[int, typer.Option(min=1, help="Local worker processes.")]
ReproThreadsOpt = Annotated[int, typer.Option(min=1, help="torch threads per task.")]
ReproOutOpt = Annotated[Path | None, typer.Option(help="Report folder (default: the spec's or docs/results/<spec>).")]
ReproRootOpt = Annotated[Path | None, typer.Option(help="Agents read and written (default checkpoints/).")]
ReproWorkOpt = Annotated[Path, typer.Option(help="Training runs, job folders, the results database.")]
ReproPlanOpt = Annotated[bool, typer.Option("--plan", help="List what would run and what is already done; run "
                                                           "nothing, write nothing.")]


@reproduce_app.callback(invoke_without_command=True)
def reproduce_grid(
    ctx: typer.Context,
    spec: Annotated[str | None, typer.Option(
        help="laptop, paper, defense (Table I), queue (every shipped agent's recipe), or a TOML file "
             "(see core/experiments/specs/).")] = None,
    ray: ReproRayOpt = None, workers: ReproWorkersOpt = 1, threads: ReproThreadsOpt = 2, out: ReproOutOpt = None,
    agents_root: ReproRootOpt = None, work_dir: ReproWorkOpt = Path("runs/experiments"), plan: ReproPlanOpt = False,
):
    """Run an experiment grid (train what is missing, attack, defend, measure) and write its report."""
    if ctx.invoked_subcommand is not None:
        return
    if spec is None:
        typer.echo(ctx.get_help())
        raise typer.Exit(code=0)
    _reproduce(spec, ray=ray, workers=workers, threads=threads, out=out, agents_root=agents_root,
               work_dir=work_dir, plan=plan)


def _show_plan(results: dict) -> None:
    for task_id, entry in results.items():
        result = entry.get("result") or {}
        if entry["status"] == "planned":
            after = entry.get("after")
            typer.echo(f"run     {task_id}" + (f"  (after {', '.join(after)})" if after else ""))
        else:
            how = "reused" if result.get("reused") else "stored" if entry.get("skipped") else entry["status"]
            typer.echo(f"{how:<7} {task_id}")
    planned = sum(e["status"] == "planned" for e in results.values())
    typer.echo(f"{planned} of {len(results)} tasks would run")


def _reproduce(spec: str, *, ray: str | None, workers: int, threads: int, out: Path | None,
               agents_root: Path | None, work_dir: Path, plan: bool) -> None:
    """Run (or with ``plan`` list) the grid of ``spec`` and write its report; the spec's measurements exported."""
    import time

    from core.agents.checkpoint import CHECKPOINT_ROOT
    from core.experiments.backends import LocalBackend, NoRunBackend, RayBackend
    from core.experiments.committed import REPO
    from core.experiments.report import write_report
    from core.experiments.runner import export_measurements, run_grid
    from core.experiments.spec import load_spec
    from core.experiments.store import ResultStore

    try:
        grid = load_spec(spec)
        backend = NoRunBackend() if plan else RayBackend(ray) if ray else LocalBackend(workers)
    except ValueError as error:
        _fail(str(error))
    work = work_dir / grid.name
    work.mkdir(parents=True, exist_ok=True)
    store = ResultStore(f"sqlite:///{(work / 'results.db').resolve()}")
    report_dir = out or (REPO / grid.out if grid.out else Path("docs/results") / grid.name)
    context = {"agents_root": str((agents_root or CHECKPOINT_ROOT).resolve()), "work_dir": str(work.resolve()),
               "out_dir": str(report_dir.resolve()), "threads": str(threads)}

    def show(p: dict) -> None:
        eta = "?" if p["eta_s"] is None else f"{p['eta_s'] / 60:.0f} min"
        typer.echo(f"[{p['elapsed_s']:>7.0f} s] done {p['done']}/{p['total']}  running {p['running']}  failed "
                   f"{p['failed']}  blocked {p['blocked']}  ETA {eta}  {' '.join(p['running_ids'])}")

    started = time.monotonic()
    try:
        results = run_grid(grid, backend, store, context, progress=None if plan else show, plan=plan)
    except ValueError as error:
        _fail(str(error))
    finally:
        backend.close()
    if plan:
        _show_plan(results)
        return
    for key in export_measurements(grid, results, Path(context["agents_root"])):
        typer.echo(f"measurement added to {grid.measure.measurements}: {key.split('@')[0]}")
    command = f"batlab reproduce --spec {spec}" + (f" --ray {ray}" if ray else "")
    for path in write_report(grid, results, Path(context["out_dir"]), command=command,
                             wall_clock_s=time.monotonic() - started, backend=backend.name):
        typer.echo(f"wrote {path}")
    if any(e["status"] != "done" for e in results.values()):
        _fail("some tasks failed or were blocked; see the report, and rerun to retry them")


@reproduce_app.command("defense")
def reproduce_defense(
    workers: ReproWorkersOpt = 1, threads: ReproThreadsOpt = 2, out: ReproOutOpt = None,
    agents_root: ReproRootOpt = None, work_dir: ReproWorkOpt = Path("runs/experiments"), plan: ReproPlanOpt = False,
):
    """Table I: the same as `batlab reproduce --spec defense` (docs/results/defense.md)."""
    _reproduce("defense", ray=None, workers=workers, threads=threads, out=out, agents_root=agents_root,
               work_dir=work_dir, plan=plan)


RECIPE_HELP = ("BAT's recipe: " + "; ".join(f"{r.name}: {r.about}" for r in BAT_RECIPES.values())
               + ". Options given explicitly (--steps, --kickstart-patience, ...) override it.")


def _with_bat_recipe(ctx: typer.Context, spec: DefenseSpec, recipe: str | None) -> DefenseSpec:
    """``spec`` with BAT's recipe (default: ``DEFAULT_BAT_RECIPE``) for the options left at their defaults."""
    if spec.method != "bat":
        if recipe is not None:
            _fail(f"--recipe is BAT's; {spec.method} takes --steps and its other options as given")
        return spec
    given = {name.removeprefix("spec__").replace("__", ".") for name in ctx.params
             if name.startswith("spec__") and getattr(ctx.get_parameter_source(name), "name", "DEFAULT") != "DEFAULT"}
    try:
        return bat_recipe(recipe).applied(spec, keep=given)
    except ValueError as error:
        _fail(f"--recipe {recipe}: {error}")


@app.command()
@config_command(spec=DEFENSE, compute=COMPUTE)
def defend(
    ctx: typer.Context,
    *,
    spec: DefenseSpec,
    compute: Compute,
    recipe: Annotated[str | None, typer.Option(help=RECIPE_HELP)] = None,
    resume: Annotated[bool, typer.Option(help="Continue the job in its folder if there is one.")] = True,
    job_dir: Annotated[Path | None, typer.Option(help="Job folder (default runs/defense/<new agent>).")] = None,
    out: Annotated[Path | None, typer.Option(help="Checkpoint root to write to (default: checkpoints/).")] = None,
):
    """Defend an agent: BAT, Extra training, Diversified Start or RADIAL-PPO; writes a new agent."""
    from core.agents.checkpoint import CHECKPOINT_ROOT
    from core.defense.jobs import JobCancelled, run
    from core.training.ppo import TrainingCollapsed

    spec = _with_bat_recipe(ctx, spec, recipe)
    compute.apply()

    def show(event: dict) -> None:
        if event["stage"] == "kickstart":
            typer.echo(f"kick-start epoch {event['epoch']:>3}/{event['epochs']}  train {event['train_loss']:.4f}  "
                       f"val {event['val_loss']:.4f} (L_o {event['val_l_o']:.4f}, L_p {event['val_l_p']:.4f})")
        elif event["stage"] == "finetune":
            _report(event)
        elif event["stage"] == "perturbed_set" and "states" in event:
            typer.echo(f"perturbed set: {len(event['states'])} start states")
        elif event["stage"] == "done":
            e = event["evaluation"]
            typer.echo(f"{event['agent']}: {e['mean']:.1f} +- {e['se']:.1f} ({e['protocol']})")

    try:
        new_id = run(spec, show, job_dir=job_dir, root=CHECKPOINT_ROOT, out_root=out, resume=resume,
                     device=compute.device)
    except JobCancelled as stopped:
        _fail(f"{stopped}; run the same command again to resume")
    except (ValueError, TrainingCollapsed) as error:
        _fail(str(error))
    typer.echo(f"wrote {new_id}")


@app.command("cross-play")
def cross_play(
    layout_name: Annotated[str, typer.Option("--layout", help="Layout name.")],
    agents: Annotated[str | None, typer.Option(
        help="Comma-separated agent ids (default: every shipped SP and FCP agent of the layout).")] = None,
    games: Annotated[int, typer.Option(min=1, help="Games per pair.")] = 100,
    steps: Annotated[int, typer.Option(min=1, help="Steps per game.")] = 800,
    seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the table as JSON.")] = False,
):
    """Every pair of agents in cross-play and each in self-play (the diagonal): mean team score over the games."""
    from core.agents.registry import list_agents, load_agent
    from core.eval import cross_play_table

    layout = _layout(layout_name)
    if agents is None:
        ids = [a["id"] for a in list_agents() if a.get("layout") == layout_name and a.get("algorithm") in ("sp", "fcp")]
    else:
        ids = list(dict.fromkeys(a.strip() for a in agents.split(",") if a.strip()))  # each agent once
    if not ids:
        _fail(f"no agents to pair on {layout_name!r}")
    models = {}
    for agent_id in ids:
        try:
            model, meta = load_agent(agent_id)
        except ValueError as error:
            _fail(str(error))
        if meta["layout"] != layout_name:
            _fail(f"{agent_id} plays {meta['layout']!r}, not {layout_name!r}")
        models[agent_id] = model
    table = cross_play_table(models, layout, games=games, steps=steps, seed=seed)
    if as_json:
        typer.echo(json.dumps({a: {b: {"mean": r.mean, "se": r.se} for b, r in row.items()} for a, row in table.items()},
                              indent=2))
        return
    names = [i.split("/")[-1] for i in ids]
    typer.echo(f"{layout_name}, {games} games x {steps} steps per pair (diagonal: self-play)")
    typer.echo(" " * 12 + "".join(f"{n:>14}" for n in names))
    for agent_id, name in zip(ids, names, strict=True):
        typer.echo(f"{name:<12}" + "".join(f"{table[agent_id][b].mean:>14.1f}" for b in ids))


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="Interface to bind (default 127.0.0.1, or BATLAB_HOST).")] = None,
    port: Annotated[int | None, typer.Option(help="FastAPI port (default 8000, or BATLAB_API_PORT).")] = None,
    viser_port: Annotated[int | None, typer.Option(help="viser port (default 8080, or BATLAB_VISER_PORT).")] = None,
    data_dir: Annotated[Path | None, typer.Option(help="Database, job folders and job-made agents (default var/).")]
    = None,
    read_only: Annotated[bool | None, typer.Option(
        "--read-only", help="Read-only demo mode: without the token, viewers may read and explore but not start "
        "jobs, upload, save or delete (or BATLAB_READ_ONLY).")] = None,
):
    """Start the dashboard: the REST API and landing page, and the viser kitchen scene beside it. Off loopback it
    requires a token (BATLAB_TOKEN, or one generated and printed as 'token: ...') unless --read-only."""
    from pydantic import ValidationError

    from app.serve import serve as run_server
    from app.settings import Settings

    overrides = {k: v for k, v in {"host": host, "api_port": port, "viser_port": viser_port,
                                   "data_dir": data_dir, "read_only": read_only}.items() if v is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as error:
        _fail(f"bad setting: {error.errors()[0]['loc'][0]}: {error.errors()[0]['msg']}")
    run_server(settings)


if __name__ == "__main__":  # pragma: no cover
    app()
