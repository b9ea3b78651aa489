"""What BAT's parts buy (issue 26): the kick-start alone, after E epochs, and the kick-start plus 0.1M-1M fine-tuning
steps, each judged by its clean score and its score under the first-order attack (white-box, against that agent).

Stages (``batlab bat-ablation STAGE``), each resumable (a finished piece is read back from ``--work``), run in one
process with one torch thread:

- ``kickstart``: BAT's perturbed set and kick-start dataset of ``<layout>/sp-s0`` (the job's own calls and seeds), then
  the paper's 100-epoch kick-start, keeping the best-validation student through every epoch E (what a kick-start
  stopped after epoch E keeps: the run is deterministic, so stopping it early is truncating it).
- ``finetune``: BAT's job (``core.defense.jobs.run``) from the kick-start stopped by ``--patience`` /
  ``--min-improvement`` (the 100-epoch run truncated there, read back as a finished kick-start), ``--steps`` PPO steps
  with the learning rate annealed over those steps (each milestone its own run: what a user of that recipe gets).
  ``--snapshots`` also keeps the policy after every update (the milestones of the one longer run, with its
  learning rate not yet annealed to 0, as a second column).
- ``evaluate``: every candidate agent not yet measured: clean (100 x 800, seed 0) and the first-order attack's 10
  states (``core.attack.engine.run_attack``, the protocol's 100 x 800 from each) -- Table I's settings.
- ``table``: docs/results/bat-ablation.json from the measurements.

CPU seconds (``time.process_time``; one thread, so the compute an idle machine spends: a paused process spends
none) are recorded beside the wall-clock of every stage. The commands that made docs/results/bat-ablation.md are
listed there.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import CHECKPOINT_ROOT, write_atomic
from core.errors import Refused

WORK = Path("runs") / "bat-ablation"
"""The default work folder (ignored by git): perturbed sets, kick-starts, fine-tune jobs, candidate agents, scores."""
TABLE = CHECKPOINT_ROOT.parent / "docs" / "results" / "bat-ablation.json"
STAGES = ("kickstart", "finetune", "kickstart-agent", "snapshots", "evaluate", "table")


def log(message: str) -> None:
    print(time.strftime("%H:%M:%S"), message, flush=True)


class Clock:
    """Wall-clock and CPU seconds of a block."""

    def __enter__(self) -> Clock:  # noqa: PYI034 (a script's class, never subclassed)
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *_exc) -> None:
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu

    def dict(self) -> dict[str, float]:
        return {"wall_s": round(self.wall, 2), "cpu_s": round(self.cpu, 2)}


def _read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


def _write(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(data, indent=1).encode())


def parent_of(layout: str) -> str:
    return f"{layout}/sp-s0"


def layout_dir(work: Path, layout: str) -> Path:
    return work / layout


def kickstart_stage(layout: str, work: Path) -> None:
    """The paper's 100-epoch kick-start with the best student through every epoch kept."""
    from core.agents.checkpoint import save_checkpoint
    from core.agents.registry import load_agent
    from core.defense.config import DefenseSpec
    from core.defense.jobs import perturbed_start_set
    from core.defense.kickstart import kickstart, kickstart_dataset
    from core.sim.layouts import load_layout
    from core.sim.perturb import units_from_json

    folder = layout_dir(work, layout)
    ks_dir = folder / "ks100"
    times_path = folder / "times.json"
    times = _read(times_path)
    progress_path = ks_dir / "kickstart_progress.json"
    if progress_path.exists() and json.loads(progress_path.read_text())["epoch"] >= 100:
        log(f"{layout}: the 100-epoch kick-start is done")
        return
    teacher, meta = load_agent(parent_of(layout))
    ring = load_layout(meta["layout"])
    spec = DefenseSpec(method="bat", agent=parent_of(layout))
    with Clock() as clock:
        found = perturbed_start_set(teacher, ring, spec)
    times.setdefault("perturbed_set", clock.dict())
    _write(folder / "perturbed_set.json", {"sets": found.sets})
    shipped = _read(CHECKPOINT_ROOT / layout / "bat_sp-s0.json").get("perturbed_set")
    same = "same" if shipped == found.sets else "DIFFERENT"
    log(f"{layout}: perturbed set {clock.dict()} (the shipped BAT agent's: {same})")
    with Clock() as clock:
        data = kickstart_dataset(teacher, ring, [units_from_json(u) for u in found.sets], spec.kickstart,
                                 seed=spec.seed, trajectories=found.trajectories)
    times.setdefault("dataset", clock.dict())
    _write(times_path, times)
    snapshots = folder / "ks_best"
    snapshots.mkdir(parents=True, exist_ok=True)

    def keep(event: dict[str, Any]) -> None:
        # At epoch e's report the best student on disk is the best through epoch e - 1.
        best = ks_dir / "kickstart_best.safetensors"
        if best.exists():
            for suffix in (".safetensors", ".json"):
                shutil.copy(best.with_suffix(suffix), snapshots / f"epoch-{event['epoch'] - 1:03d}{suffix}")
        log(f"{layout}: epoch {event['epoch']} val {event['val_loss']:.4f} best {event['best_val_loss']:.4f} "
            f"({event['seconds']} s)")

    with Clock() as clock:
        student, summary = kickstart(teacher, data, replace(spec.kickstart, epochs=100), seed=spec.seed,
                                     state_dir=ks_dir, progress=keep)
    save_checkpoint(snapshots / "epoch-100.safetensors", student, {"val_loss": summary["best_val_loss"]})
    times = _read(times_path)
    times["kickstart_100"] = {**clock.dict(), "epoch_seconds": [r["seconds"] for r in summary["history"][1:]]}
    _write(times_path, times)
    log(f"{layout}: kick-start done, best epoch {summary['best_epoch']} ({clock.dict()})")


def stop_epoch(history: list[dict[str, Any]], patience: int | None, min_improvement: float) -> int:
    """The epoch the kick-start stops after (the last one when patience never triggers)."""
    from core.defense.config import KickstartConfig
    from core.defense.kickstart import early_stop_epoch

    config = KickstartConfig(patience=patience, min_improvement=min_improvement)
    return early_stop_epoch(history, config) or history[-1]["epoch"]


def recipe_tag(patience: int | None, min_improvement: float) -> str:
    return "ks100" if patience is None else f"ks-p{patience}-d{min_improvement:g}"


def _truncated_kickstart(folder: Path, job_dir: Path, patience: int | None, min_improvement: float) -> int:
    """Write the 100-epoch run stopped by ``patience`` into ``job_dir`` as a finished kick-start; its stop epoch."""
    history = json.loads((folder / "ks100" / "kickstart_progress.json").read_text())["history"]
    epoch = stop_epoch(history, patience, min_improvement)
    kept = history[: epoch + 1]
    job_dir.mkdir(parents=True, exist_ok=True)
    sets = json.loads((folder / "perturbed_set.json").read_text())["sets"]
    (job_dir / "perturbed_set.json").write_text(json.dumps(sets))  # the job's own format: the sets alone
    for suffix in (".safetensors", ".json"):
        shutil.copy(folder / "ks_best" / f"epoch-{epoch:03d}{suffix}", job_dir / f"kickstart_best{suffix}")
    best = min(r["val_loss"] for r in kept)
    (job_dir / "kickstart_progress.json").write_text(json.dumps(
        {"epoch": epoch, "best_loss": best, "history": kept, "truncated_from": "ks100"}))
    return epoch


def kickstart_agent(layout: str, work: Path, patience: int | None, min_improvement: float) -> str:
    """The kick-started student alone (no fine-tuning) as an agent under ``work/agents/<tag>``; its id."""
    from core.agents.checkpoint import load_checkpoint, save_checkpoint

    folder = layout_dir(work, layout)
    history = json.loads((folder / "ks100" / "kickstart_progress.json").read_text())["history"]
    epoch = stop_epoch(history, patience, min_improvement)
    tag = recipe_tag(patience, min_improvement)
    weights = work / "agents" / tag / layout / "bat_sp-s0.safetensors"
    if not weights.exists():
        model, _ = load_checkpoint(folder / "ks_best" / f"epoch-{epoch:03d}.safetensors")
        save_checkpoint(weights, model, {
            "layout": layout, "seed": 0, "algorithm": "bat_sp", "parent": parent_of(layout), "defense": "bat",
            "ablation": {"kickstart": tag, "stop_epoch": epoch, "finetune_steps": 0}})
    return f"{tag}/{layout}"


def finetune_tag(patience: int | None, min_improvement: float, steps: int, fast_updates: bool = False,
                 seed: int = 0) -> str:
    """The name of a fine-tune candidate: its kick-start, its steps, ``-fu`` with the fast update shape, ``-sN``."""
    return (f"{recipe_tag(patience, min_improvement)}-ft{steps}" + ("-fu" if fast_updates else "")
            + (f"-s{seed}" if seed else ""))


def finetune_stage(layout: str, work: Path, steps: int, patience: int | None, min_improvement: float,
                   snapshots: bool, fast_updates: bool = False, seed: int = 0) -> None:
    """BAT's job from the truncated kick-start, ``steps`` fine-tuning steps (with ``fast_updates``: the fast
    self-play recipe's update shape, ``FAST_UPDATES``; ``seed``: the fine-tune's PPO seed); the agent under
    work/agents/<tag>."""
    from core.defense.config import DefenseSpec, KickstartConfig
    from core.defense.jobs import run
    from core.training.config import FAST_UPDATES

    folder = layout_dir(work, layout)
    tag = finetune_tag(patience, min_improvement, steps, fast_updates, seed)
    out_root = work / "agents" / tag
    if (out_root / layout / "bat_sp-s0.json").exists():
        log(f"{layout}: {tag} is done")
        return
    job_dir = folder / "jobs" / tag
    if not (job_dir / "kickstart_progress.json").exists():
        epoch = _truncated_kickstart(folder, job_dir, patience, min_improvement)
        log(f"{layout}: {tag}: kick-start stopped after epoch {epoch}")
    ppo = {"bf16": False, **({"snapshot_every": 1} if snapshots else {}), **(FAST_UPDATES if fast_updates else {})}
    spec = DefenseSpec(method="bat", agent=parent_of(layout), steps=steps, ppo=ppo, seed=seed,
                       kickstart=KickstartConfig(patience=patience, min_improvement=min_improvement))

    def show(event: dict[str, Any]) -> None:
        if event["stage"] == "finetune" and event["update"] % 10 == 0:
            log(f"{layout}: {tag} update {event['update']}/{event['total_updates']} "
                f"score {event['charts/episode_score']:.1f} {event['perf/steps_per_s']:.0f} steps/s")

    with Clock() as clock:
        run(spec, show, job_dir=job_dir, out_root=out_root)
    times = _read(folder / "times.json")
    times.setdefault("finetune", {})[tag] = clock.dict()  # the last call's (a resumed run: only what was left)
    _write(folder / "times.json", times)
    log(f"{layout}: {tag} done ({clock.dict()})")


def snapshot_agents(layout: str, work: Path, tag: str, milestones: list[int]) -> list[str]:
    """The policies of the run ``tag`` after the update of each milestone step count, as agents; their ids."""
    from core.agents.checkpoint import load_checkpoint, save_checkpoint

    ids = []
    run_dir = layout_dir(work, layout) / "jobs" / tag / "finetune" / "snapshots"
    for steps in milestones:
        update = -(-steps // 3200)
        source = run_dir / f"update-{update:06d}.safetensors"
        if not source.exists():
            continue
        name = f"{tag}-at{steps}"
        weights = work / "agents" / name / layout / "bat_sp-s0.safetensors"
        if not weights.exists():
            model, meta = load_checkpoint(source)
            save_checkpoint(weights, model, {"layout": layout, "seed": 0, "algorithm": "bat_sp", "defense": "bat",
                                             "parent": parent_of(layout), "steps": meta["steps"],
                                             "ablation": {"snapshot_of": tag, "update": update}})
        ids.append(f"{name}/{layout}")
    return ids


def evaluate_agent(candidate: str, work: Path, *, methods: tuple[str, ...] = ("first-order",)) -> dict[str, Any]:
    """Clean and first-order-attacked scores of ``<tag>/<layout>`` (or ``shipped/<layout>/<name>``), cached."""
    from core.attack.engine import AttackConfig, run_attack

    cache_path = work / "measurements.json"
    cache = _read(cache_path)
    key = f"{candidate}|{','.join(methods)}"
    if key in cache:
        return cache[key]
    if candidate.startswith("shipped/"):
        agent, root = candidate.removeprefix("shipped/"), CHECKPOINT_ROOT
    else:
        tag, layout = candidate.split("/")
        agent, root = f"{layout}/bat_sp-s0", work / "agents" / tag
    with Clock() as clock:
        result = run_attack(agent, AttackConfig(), root=root, methods=methods)
    entry = {"clean": {"mean": result.no_attack.mean, "se": result.no_attack.se}, "seconds": clock.dict()}
    for method in methods:
        evaluation = result.methods[method].evaluation
        entry[method] = None if evaluation is None else {"mean": evaluation.mean, "se": evaluation.se}
    cache = _read(cache_path)
    cache[key] = entry
    _write(cache_path, cache)
    log(f"{candidate}: clean {entry['clean']['mean']:.1f}, {methods}: "
        f"{[None if entry[m] is None else round(entry[m]['mean'], 1) for m in methods]} ({clock.dict()})")
    return entry


def _kickstart_cpu(times: dict[str, Any], history: list[dict[str, Any]], epochs: int) -> float:
    """CPU seconds of a kick-start run to ``epochs``: the 100-epoch run's CPU time, pro rata by its epochs' wall
    seconds (the initial validation counted as one epoch)."""
    wall = [r["seconds"] for r in history[1:]]
    share = (1 + sum(wall[:epochs])) / (1 + sum(wall))
    return times["kickstart_100"]["cpu_s"] * share


def rows(layout: str, work: Path, patience: int, min_improvement: float) -> list[dict[str, Any]]:
    """The ablation's rows of one layout, with CPU seconds of the job each one's recipe runs."""
    folder = layout_dir(work, layout)
    times, cache = _read(folder / "times.json"), _read(work / "measurements.json")
    history = json.loads((folder / "ks100" / "kickstart_progress.json").read_text())["history"]
    fixed = times["perturbed_set"]["cpu_s"] + times["dataset"]["cpu_s"]
    early = stop_epoch(history, patience, min_improvement)
    kept = min(history[: early + 1], key=lambda r: r["val_loss"])["epoch"]
    best100 = min(history, key=lambda r: r["val_loss"])["epoch"]
    tag = recipe_tag(patience, min_improvement)
    ks_cpu = {"early": fixed + _kickstart_cpu(times, history, early),
              "full": fixed + _kickstart_cpu(times, history, 100)}
    finetune = times.get("finetune", {})
    full_run = finetune.get(f"{tag}-ft1000000", {}).get("cpu_s")
    table = [
        ("original agent (no defense)", f"shipped/{layout}/sp-s0", None, 0, None),
        ("full BAT, shipped (Table I: 100 epochs + 1M steps)", f"shipped/{layout}/bat_sp-s0", f"100 (kept {best100}*)",
         1_000_000, None),
        ("kick-start alone, 100 epochs", f"ks100/{layout}", f"100 (kept {best100})", 0, ks_cpu["full"]),
        ("kick-start alone, early-stopped", f"{tag}/{layout}", f"{early} (kept {kept})", 0, ks_cpu["early"]),
    ]
    for steps in (100_000, 250_000, 500_000, 1_000_000):
        cpu = finetune.get(f"{tag}-ft{steps}", {}).get("cpu_s")
        table.append((f"early-stopped kick-start + {steps / 1e6:g}M steps", f"{tag}-ft{steps}/{layout}",
                      f"{early} (kept {kept})", steps, None if cpu is None else ks_cpu["early"] + cpu))
    for seed in (0, 1, 2):
        fast = finetune_tag(patience, min_improvement, 1_000_000, fast_updates=True, seed=seed)
        cpu = finetune.get(fast, {}).get("cpu_s")
        table.append((f"early-stopped kick-start + 1M steps, fast updates (the fast recipe), seed {seed}",
                      f"{fast}/{layout}", f"{early} (kept {kept})", 1_000_000,
                      None if cpu is None else ks_cpu["early"] + cpu))
    for steps in (100_000, 250_000):
        cpu = finetune.get(f"ks100-ft{steps}", {}).get("cpu_s")
        table.append((f"100-epoch kick-start + {steps / 1e6:g}M steps", f"ks100-ft{steps}/{layout}",
                      f"100 (kept {best100})", steps, None if cpu is None else ks_cpu["full"] + cpu))
    for steps in (100_000, 250_000, 500_000):
        cpu = None if full_run is None else ks_cpu["early"] + full_run * steps / 1_000_000
        table.append((f"the 1M run's policy after {steps / 1e6:g}M steps (learning rate not annealed)",
                      f"{tag}-ft1000000-at{steps}/{layout}", f"{early} (kept {kept})", steps, cpu))
    out = []
    for name, candidate, epochs, steps, cpu in table:
        measured = {key.split("|")[1]: value for key, value in cache.items() if key.split("|")[0] == candidate}
        if not measured:
            continue
        entry = {"recipe": name, "candidate": candidate, "kickstart_epochs": epochs, "finetune_steps": steps,
                 "cpu_s": None if cpu is None else round(cpu, 1), "clean": next(iter(measured.values()))["clean"]}
        for methods, value in measured.items():
            for method in methods.split(","):
                entry[method] = value.get(method)
        out.append(entry)
    return out


def table_stage(layouts: list[str], work: Path, patience: int, min_improvement: float, out: Path) -> None:
    """docs/results/bat-ablation.json and the markdown table (printed), every score with its share of full BAT's."""
    document: dict[str, Any] = {"patience": patience, "min_improvement": min_improvement, "layouts": {}}
    lines = ["| layout | recipe | kick-start epochs | fine-tune steps | CPU s | clean | first-order | strongest |",
             "|---|---|---|---|---|---|---|---|"]
    for layout in layouts:
        entries = rows(layout, work, patience, min_improvement)
        document["layouts"][layout] = entries
        full = next((e for e in entries if e["candidate"].endswith("bat_sp-s0")), None)

        def cell(entry, method, full=full):
            value = entry.get(method)
            if value is None:
                return "-"
            text = f"{value['mean']:.1f} +- {value['se']:.1f}"
            if full is not None and full.get(method) and entry is not full:
                text += f" ({100 * value['mean'] / full[method]['mean']:.0f}%)"
            return text

        for e in entries:
            lines.append(f"| {layout} | {e['recipe']} | {e['kickstart_epochs'] or '-'} | {e['finetune_steps']:,} | "
                         f"{e['cpu_s'] if e['cpu_s'] is not None else '-'} | {cell(e, 'clean')} | "
                         f"{cell(e, 'first-order')} | {cell(e, 'strongest')} |")
    _write(out, document)
    print("\n".join(lines))


def run_stage(stage: str, layout: str, work: Path = WORK, *, steps: int = 250_000, patience: int | None = None,
              min_improvement: float = 0.0, snapshots: bool = False, fast_updates: bool = False, seed: int = 0,
              candidates: Sequence[str] = (), methods: Sequence[str] = ("first-order",), out: Path = TABLE) -> None:
    """One stage of the ablation (module docstring); ``layout``: comma-separated layouts for ``table``."""
    torch.set_num_threads(1)
    if stage == "kickstart":
        kickstart_stage(layout, work)
    elif stage == "kickstart-agent":
        print(kickstart_agent(layout, work, patience, min_improvement))
    elif stage == "finetune":
        finetune_stage(layout, work, steps, patience, min_improvement, snapshots, fast_updates, seed)
    elif stage == "snapshots":
        print(snapshot_agents(layout, work, f"{recipe_tag(patience, min_improvement)}-ft{steps}",
                              [100_000, 250_000, 500_000]))
    elif stage == "table":
        table_stage(layout.split(","), work, patience or 5, min_improvement, out)
    elif stage == "evaluate":
        for candidate in candidates:
            evaluate_agent(candidate, work, methods=tuple(methods))
    else:
        raise Refused(f"unknown stage {stage!r}; choose from {', '.join(STAGES)}")
