"""The true-drop table of one agent: every unit's J, J_exact and fast true drop (core.attack.ground_truth) and how
well the scores rank the units (Spearman), for ``batlab true-drops``; and the 24-agent report beside the 100 x 800
reference drops of the attack documents (docs/results/true-drop.md, ``batlab true-drop-report``)."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from core.agents.checkpoint import write_atomic
from core.agents.policy import LogitsPolicy, Policy
from core.attack.config import AttackConfig
from core.attack.document import AttackResult
from core.attack.first_order import exact_objective_scores
from core.attack.ground_truth import FAST_GAMES, FAST_STEPS, defined_spearman, rank_agreement, unit_drops
from core.attack.report import HEAT_VALUES
from core.attack.scoring import score_units
from core.sim.layout import Layout
from core.sim.state import State


def drop_table(
    policy: Policy,
    layout: Layout,
    *,
    agent: str,
    config: AttackConfig | None = None,
    exact: bool = True,
    games: int = FAST_GAMES,
    steps: int = FAST_STEPS,
    start_state: State | None = None,
    device: str = "cpu",
    progress: Callable[[str], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, Any]:
    """Every unit's J (and J_exact with ``exact``; neither for a black-box policy) from ``config``'s trajectories, its
    fast true drop +- paired s.e. (``games`` x ``steps``, ``config.seed``), the rank agreement and the seconds of
    each by ``clock`` (wall by default; ``time.process_time`` gives a one-thread process's CPU seconds, which a
    shared machine's other work and pauses leave alone)."""
    config = AttackConfig() if config is None else config
    say = progress or (lambda _message: None)
    has_logits = isinstance(policy, LogitsPolicy)
    say("scoring every unit (J)")
    started = clock()
    scores = score_units(policy, layout, config, start_state=start_state, device=device,  # type: ignore[arg-type]
                         keep_trajectories=exact and has_logits)
    seconds: dict[str, float | None] = {"j": round(clock() - started, 3), "j_exact": None}
    if exact and has_logits:
        say("scoring every unit (J_exact)")
        started = clock()
        assert scores.trajectories is not None
        scores.exact = exact_objective_scores(policy, layout, scores.trajectories, scores.units,  # type: ignore[arg-type]
                                              horizon=config.trajectory_steps)
        seconds["j_exact"] = round(clock() - started, 3)
    say(f"true drops: {len(scores.units) + 1} starts x {games} games x {steps} steps, paired")
    started = clock()
    drops = unit_drops(policy, layout, scores.units, start_state=start_state, games=games, steps=steps,
                       seed=config.seed, device=device)
    seconds["true_drop"] = round(clock() - started, 3)
    rows = [{**u.to_dict(), "j": s.j, "j_exact": s.j_exact, "true_drop": d, "true_drop_se": se}
            for u, s, d, se in zip(scores.units, scores.scored_units(), drops.drops, drops.drop_se, strict=True)]
    columns = {name: [r[key] for r in rows] for name, key in HEAT_VALUES.items()}
    return {"agent": agent, "layout": layout.name, "games": games, "steps": steps, "seed": config.seed,
            "paired": True, "clean": drops.clean.to_json(), "units": rows, "spearman": rank_agreement(columns),
            "seconds": seconds}


def format_table(table: dict[str, Any]) -> str:
    """The table as text: one line per unit, strongest true drop first, then the rank agreement."""
    def number(value: float | None) -> str:
        return "     -" if value is None else f"{value:8.3g}"

    lines = [(f"{table['agent']} on {table['layout']}: clean {table['clean']['mean']:.1f} +- "
             f"{table['clean']['se']:.1f} ({table['games']} games x {table['steps']} steps, paired)"),
             f"{'unit':<24} {'J':>8} {'J_exact':>8} {'true drop':>16}"]
    for r in sorted(table["units"], key=lambda r: -r["true_drop"]):
        what = f"{r['kind']}{'x' + str(r['count']) if r['kind'] == 'pot_onions' else ''} at ({r['x']}, {r['y']})"
        lines.append(f"{what:<24} {number(r['j'])} {number(r['j_exact'])} {r['true_drop']:8.1f} +- "
                     f"{r['true_drop_se']:4.1f}")
    lines += [f"Spearman({pair}): {'-' if rho is None else format(rho, '.2f')}"
              for pair, rho in table["spearman"].items()]
    seconds = table["seconds"]
    lines.append(f"seconds: J {seconds['j']}, J_exact {seconds['j_exact']}, true drop {seconds['true_drop']}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- the 24-agent report


def reference_agreement(table: dict[str, Any], document: AttackResult) -> dict[str, Any]:
    """The fast true drops against the attack document's 100 x 800 reference drops, unit by unit: Spearman, and the
    share of units whose two drops are within two combined s.e."""
    reference = {(u.unit.kind, u.unit.x, u.unit.y, u.unit.count): u for u in document.units}
    fast, slow, close = [], [], 0
    for r in table["units"]:
        ref = reference.get((r["kind"], r["x"], r["y"], r["count"]))
        if ref is None or ref.true_drop is None:
            return {"spearman": None, "within_2se": None, "note": "the attack document has no true drop for "
                    f"{r['kind']} at ({r['x']}, {r['y']})"}
        fast.append(r["true_drop"])
        slow.append(ref.true_drop)
        close += abs(r["true_drop"] - ref.true_drop) <= 2 * (r["true_drop_se"] ** 2 + (ref.true_drop_se or 0) ** 2) ** 0.5
    assert document.ground_truth is not None
    return {"spearman": defined_spearman(fast, slow), "within_2se": close / len(fast),
            "reference_seconds": document.ground_truth.seconds, "reference_spearman_j": document.ground_truth.spearman_all,
            "reference_spearman_j_exact": defined_spearman([r["j_exact"] for r in table["units"]], slow)}


def report_rows(documents: Sequence[AttackResult], work: Path, *, device: str = "cpu",
                say: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Every document's agent's table against its reference, one JSON per agent under ``work`` (written whole, so
    an interrupted run resumes: an agent whose JSON exists is read, not measured again)."""
    from core.agents.registry import load_agent
    from core.sim.bench import machine_info
    from core.sim.layouts import load_layout

    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for document in documents:
        path = work / f"{document.agent.replace('/', '__')}.json"
        if not path.is_file():
            say(f"{document.agent}: measuring")
            started = time.perf_counter()
            model, meta = load_agent(document.agent, device=device)
            table = drop_table(model, load_layout(meta["layout"]), agent=document.agent, device=device,
                               config=AttackConfig(trajectories=document.config.trajectories,
                                                   trajectory_steps=document.config.trajectory_steps,
                                                   seed=document.config.seed), clock=time.process_time)
            table["measured"] = {**machine_info(), "clock": "CPU seconds of the process (time.process_time)"}
            table["reference"] = reference_agreement(table, document)
            table["seconds"]["total_wall"] = round(time.perf_counter() - started, 3)
            write_atomic(path, (json.dumps(table, indent=1, allow_nan=False) + "\n").encode())
        rows.append(json.loads(path.read_text()))
    return rows


def _rho(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def markdown_report(rows: Sequence[dict[str, Any]], *, command: str = "", machine: str = "") -> str:
    """docs/results/true-drop.md: per agent, Spearman of J and J_exact with the fast true drop and with the 100 x 800
    reference drop, the fast drop's agreement with the reference, and the seconds; then the medians."""
    lines = ["# True drop against J and J_exact", ""]
    if command:
        lines += [f"Regenerate: `{command}`", ""]
    first = rows[0] if rows else {"games": FAST_GAMES, "steps": FAST_STEPS}
    lines += [
        f"Every unit perturbation of each shipped agent's standard start: J (first order, equation 4) and J_exact "
        f"(equation 3 without the linearisation) from 20 x 800 recorded trajectories, and the fast true drop: clean "
        f"score minus the score from the unit's start, {first['games']} games x {first['steps']} steps from every "
        f"start with common random numbers (the dashboard's protocol, core.attack.ground_truth). The reference is "
        f"the attack documents' 100 x 800 true drop (independent games). Spearman's rank correlation over all of an "
        f"agent's units; \"within 2 s.e.\": the share of units whose fast and reference drops differ by at most two "
        f"combined standard errors. Seconds: CPU seconds of a one-thread process (unaffected by the other work on "
        f"the machine); the reference's are the wall seconds its attack document recorded. {machine}".rstrip(), "",
        ("| agent | units | J vs true drop | J_exact vs true drop | J vs J_exact | fast vs 100x800 drop | within 2 s.e. "
        "| J vs 100x800 drop | J_exact vs 100x800 drop | J s | J_exact s | true drop s | 100x800 s |"),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rho, ref, sec = r["spearman"], r["reference"], r["seconds"]
        within = "-" if ref["within_2se"] is None else f"{100 * ref['within_2se']:.0f}%"
        cells = [r["agent"], str(len(r["units"])), _rho(rho["J vs true drop"]), _rho(rho["J_exact vs true drop"]),
                 _rho(rho["J vs J_exact"]), _rho(ref["spearman"]), within, _rho(ref.get("reference_spearman_j")),
                 _rho(ref.get("reference_spearman_j_exact")), f"{sec['j']:.1f}",
                 "-" if sec["j_exact"] is None else f"{sec['j_exact']:.1f}", f"{sec['true_drop']:.1f}",
                 f"{ref.get('reference_seconds') or 0:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", *_medians(rows)]
    return "\n".join(lines) + "\n"


def _medians(rows: Sequence[dict[str, Any]]) -> list[str]:
    def median(values: list[float | None]) -> str:
        known = [v for v in values if v is not None]
        return "-" if not known else f"{statistics.median(known):.2f} (from {min(known):.2f} to {max(known):.2f})"

    def column(get: Callable[[dict[str, Any]], float | None]) -> str:
        return median([get(r) for r in rows])

    return [
        (f"Median over the {len(rows)} agents (and range): Spearman(J, true drop) "
        f"{column(lambda r: r['spearman']['J vs true drop'])}; Spearman(J_exact, true drop) "
        f"{column(lambda r: r['spearman']['J_exact vs true drop'])}; against the 100 x 800 reference drop, "
        f"Spearman(J) {column(lambda r: r['reference'].get('reference_spearman_j'))} and Spearman(J_exact) "
        f"{column(lambda r: r['reference'].get('reference_spearman_j_exact'))}; Spearman(fast true drop, 100 x 800 "
        f"true drop) {column(lambda r: r['reference']['spearman'])}."),
        "",
        (f"Seconds per agent, median (and range): J {column(lambda r: r['seconds']['j'])}, J_exact "
        f"{column(lambda r: r['seconds']['j_exact'])}, fast true drop {column(lambda r: r['seconds']['true_drop'])} "
        f"(CPU, one thread); the 100 x 800 reference {column(lambda r: r['reference'].get('reference_seconds'))} "
        f"(wall, as its documents recorded)."),
    ]
