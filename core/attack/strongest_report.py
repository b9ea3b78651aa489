"""The strongest attack on many agents: one document per agent (resumable), and the table of docs/results/strongest.md.

``attack_strongest`` writes ``<folder>/<layout>__<name>/attack.json`` (the engine's document with the ``strongest``
method, its states evaluated with the protocol and the clean start) unless a document for the same weights and
settings is there already, so a long run that stops is continued by running it again. ``strongest_table`` sets each
agent's strongest score beside its clean, first-order and search scores from its Figure-4 document
(``docs/results/attacks/``) with every method's seconds, and says whether the goal held: at most 5% of the clean
score left, or at most the search attack's score plus two combined standard errors.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from core.agents.checkpoint import CHECKPOINT_ROOT, write_atomic
from core.agents.registry import read_sidecar
from core.attack.config import AttackConfig
from core.attack.document import AttackResult, Evaluation
from core.attack.engine import run_attack
from core.attack.results import ATTACK_DOCUMENTS, document_path
from core.errors import Refused

STRONGEST_DOCUMENTS = ATTACK_DOCUMENTS.parent / "strongest"
"""Where the strongest attack's documents of the shipped agents are committed: <layout>__<name>/attack.json."""
CLEAN_SHARE = 0.05
"""The goal's first arm: the attack leaves at most this share of the clean score."""
SECONDS_GOAL = {"coordination_ring": 30.0, "matrix": 90.0}
"""The goal's time on this machine, unit scoring and search (the protocol's evaluation apart), where one is set."""


def read_current(path: Path, weights_sha256: str | None, config: AttackConfig) -> AttackResult | None:
    """The document at ``path`` when it was computed for these weights with these settings, else None."""
    try:
        document = AttackResult.read(path)
    except Refused:
        return None
    if weights_sha256 is None or document.agent_sha256 != weights_sha256 or document.config.to_key() != config.to_key():
        return None
    return document if "strongest" in document.methods else None


def attack_strongest(agent_id: str, folder: Path = STRONGEST_DOCUMENTS, config: AttackConfig | None = None, *,
                     root: Path = CHECKPOINT_ROOT, device: str = "cpu",
                     say: Callable[[str], None] = lambda _message: None) -> tuple[AttackResult, bool]:
    """The agent's strongest-attack document under ``folder``: read when current, else computed and written
    (whole, through a temporary file). Returns it and whether it was computed now."""
    config = config or AttackConfig()
    meta = read_sidecar(agent_id, root=root)
    if meta is None:
        raise Refused(f"no agent {agent_id!r}")
    path = document_path(agent_id, folder)
    found = read_current(path, meta.get("weights_sha256"), config)
    if found is not None:
        return found, False
    document = run_attack(agent_id, config, methods=("strongest",), root=root, device=device, progress=say)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, (json.dumps(document.to_json(), indent=1, allow_nan=False) + "\n").encode())
    return document, True


def _cell(evaluation: Evaluation | None) -> str:
    return "-" if evaluation is None else f"{evaluation.mean:.1f} +- {evaluation.se:.1f}"


def method_seconds(document: AttackResult, method: str) -> float | None:
    """A method's own seconds in a document: unit scoring (trajectories, J, J_exact when computed) and the method;
    the search attack scores no unit, so its seconds are its own alone."""
    seconds = document.seconds or {}
    if method not in seconds:
        return None
    scoring = 0.0 if method == "search" else sum(v for k, v in seconds.items() if k.startswith("first_order_"))
    return round(scoring + seconds[method], 1)


def strongest_cpu_seconds(document: AttackResult) -> float | None:
    """The strongest attack's process CPU seconds (scoring and races) as its document recorded them."""
    entry = document.methods.get("strongest")
    if entry is None or not entry.cpu_seconds:
        return None
    return round(sum(entry.cpu_seconds.values()), 1)


def goal_held(strongest: Evaluation, clean: Evaluation | None, search: Evaluation | None) -> tuple[bool, str]:
    """Whether the strongest attack met its score goal, and by which arm."""
    if clean is not None and strongest.mean <= CLEAN_SHARE * clean.mean:
        return True, f"<= {CLEAN_SHARE:.0%} of clean"
    if search is not None and strongest.mean <= search.mean + 2 * (strongest.se ** 2 + search.se ** 2) ** 0.5:
        return True, "<= search + 2 s.e."
    return False, "no"


def table_row(agent_id: str, figure: AttackResult | None, strongest: AttackResult | None) -> tuple[str, dict]:
    """One agent's markdown row and what it counted (goal held, seconds)."""
    clean = figure.no_attack if figure else (strongest.no_attack if strongest else None)
    first = figure.evaluation("first-order") if figure else None
    search = figure.evaluation("search") if figure else None
    ours = strongest.evaluation("strongest") if strongest else None
    if ours is None:
        cells = [_cell(clean), _cell(first), _cell(search), "pending", "-", "-", "-", "-", "-", "-"]
        return f"| {agent_id} | " + " | ".join(cells) + " |", {"pending": True}
    held, how = goal_held(ours, clean, search)
    seconds = {m: method_seconds(d, m) if d else None
               for m, d in (("first-order", figure), ("search", figure), ("strongest", strongest))}
    cpu = strongest_cpu_seconds(strongest)
    limit = SECONDS_GOAL.get(strongest.layout)
    in_time = None if limit is None or cpu is None else cpu <= limit
    share = f"{ours.mean / clean.mean:.0%}" if clean and clean.mean > 0 else "-"
    shown = ["-" if s is None else f"{s:.0f}" for s in (*seconds.values(), cpu)]
    time_cell = "-" if in_time is None else f"{'yes' if in_time else 'no'} (<= {limit:.0f} s)"
    verdict = f"{'yes' if held else 'NO'}: {how}; time {time_cell}"
    cells = [_cell(clean), _cell(first), _cell(search), _cell(ours), share, *shown, verdict]
    return f"| {agent_id} | " + " | ".join(cells) + " |", {"held": held, "in_time": in_time}


def strongest_table(agents: Sequence[str], *, figure_documents: Path = ATTACK_DOCUMENTS,
                    strongest_documents: Path = STRONGEST_DOCUMENTS, command: str = "") -> str:
    """docs/results/strongest.md: per agent its clean, first-order, search and strongest scores, each method's
    seconds and whether the goal held (see the module docstring); pending where no strongest document exists."""
    lines = ["# The strongest attack on the shipped agents", ""]
    if command:
        lines += [f"Regenerate: `{command}`", ""]
    lines += [("Team score over 100 games x 800 steps from each of the method's k = 10 states (mean +- s.e. over all "
               "games of all states), budget epsilon = 3. No attack, first-order and search from the Figure-4 "
               "documents (docs/results/attacks/), strongest from docs/results/strongest/. Seconds: each method's "
               "own, as its document recorded them (unit scoring, i.e. trajectories and J, plus the method; the "
               "search scores no unit; the protocol's evaluation of the states is not counted). The strongest "
               "attack's documents were made in the background on this project's shared 2-core machine, one torch "
               "thread each, two at a time beside other work, so its wall-clock seconds were measured under load; "
               "its CPU seconds (the process's, one thread) are what it takes on an idle core, and the re-timing "
               "with the background jobs paused is on [Performance](../performance.md). The first-order and search "
               "seconds are those their Figure-4 documents recorded when they were made. Goal: at most "
               f"{CLEAN_SHARE:.0%} of the clean score left, or at most the search attack's score + 2 combined s.e.; "
               "time (CPU s) at most 30 s on coordination_ring and 90 s on matrix."), ""]
    lines += [("| agent | no attack | first-order | search | strongest | strongest / no attack | first-order s | "
               "search s | strongest s | strongest CPU s | goal |"), "|---|---|---|---|---|---|---|---|---|---|---|"]
    counted = []
    for agent_id in agents:
        figure = _read(document_path(agent_id, figure_documents))
        strongest = _read(document_path(agent_id, strongest_documents))
        row, count = table_row(agent_id, figure, strongest)
        lines.append(row)
        counted.append(count)
    done = [c for c in counted if not c.get("pending")]
    timed = [c for c in done if c["in_time"] is not None]
    lines += ["", (f"Goal held on {sum(c['held'] for c in done)} of {len(done)} agents measured "
                   f"({len(counted) - len(done)} pending); in time on {sum(c['in_time'] for c in timed)} of "
                   f"{len(timed)} with a time goal.")]
    return "\n".join(lines) + "\n"


def _read(path: Path) -> AttackResult | None:
    try:
        return AttackResult.read(path)
    except Refused:
        return None


def summary(document: AttackResult) -> dict[str, Any]:
    """The strongest attack's score and seconds in one document, for progress lines."""
    evaluation = document.evaluation("strongest")
    return {"agent": document.agent, "strongest": None if evaluation is None else round(evaluation.mean, 1),
            "seconds": method_seconds(document, "strongest")}
