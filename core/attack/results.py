"""Aggregate attack documents (``batlab attack ... --out DIR``) into the paper's Figure-4 table, as markdown.

One row per agent: the evaluated mean +- s.e. under No attack, Random, Random_F, Transfer and our first-order attack
(and the search attack when present), Spearman(J, true drop) when the ground truth was computed. Then every claim the
paper's text makes about its Figure 4 (its numbers are in the figure only, not in the source), checked per agent and
counted: each comparison "a < b" holds when a is below b by more than two combined standard errors. Then the same
per (layout, algorithm) panel, its agents pooled as the figure's bars are (``attack_figure``), and the claims checked
once per panel.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.attack.document import AttackResult, Evaluation, MethodResult, as_attack_result
from core.paper import paper_cell

PAPER_ATTACKS = ("No attack", "Random", "Our attack")  # Table I's attack conditions, the paper's numbers column
# Where scripts/attack_all.sh writes the shipped agents' attack documents: <layout>__<name>/attack.json.
ATTACK_DOCUMENTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "attacks"


def document_path(agent_id: str, documents: Path = ATTACK_DOCUMENTS) -> Path:
    """The attack document of agent ``<layout>/<name>`` under ``documents``."""
    return Path(documents) / agent_id.replace("/", "__") / "attack.json"


def _brief(evaluation: Evaluation) -> dict[str, Any]:
    return {"mean": evaluation.mean, "se": evaluation.se, "games": evaluation.games, "steps": evaluation.steps}


def _method_summary(entry: MethodResult, with_states: bool) -> dict[str, Any]:
    evaluation = entry.evaluation
    summary: dict[str, Any] = {"evaluated": evaluation is not None, "states": len(entry.states)}
    if evaluation is not None:
        summary.update(_brief(evaluation))
    if with_states:
        per_state = evaluation.per_state if evaluation is not None else [None] * len(entry.states)
        summary["start_states"] = [{"units": [u.to_dict() for u in state.units],
                                    "mean": None if score is None else score.mean}
                                   for state, score in zip(entry.states, per_state, strict=True)]
    return summary


def document_summary(document: AttackResult | Mapping[str, Any], *, weights_sha256: str | None = None,
                     with_states: bool = True) -> dict[str, Any]:
    """What a reader needs from an attack document without its per-unit table: every method's evaluation (mean, s.e.,
    states, games x steps) and, ``with_states``, its start states as unit lists with each state's own mean; the
    clean score, Spearman(J, true drop) and the settings. ``current`` says whether the document was computed on the
    weights whose hash is ``weights_sha256`` (None when no hash is given)."""
    result = as_attack_result(document)
    truth = result.ground_truth
    return {
        "agent": result.agent, "layout": result.layout, "algorithm": result.algorithm,
        "current": None if weights_sha256 is None else result.agent_sha256 == weights_sha256,
        "config": result.config.to_json(),
        "no_attack": None if result.no_attack is None else _brief(result.no_attack),
        "methods": {name: _method_summary(entry, with_states) for name, entry in result.methods.items()},
        "spearman": None if truth is None else {"all": truth.spearman_all, "kept": truth.spearman_kept},
        "seconds": round(result.total_seconds, 1),
    }


COLUMNS = (("no attack", None), ("Random", "random"), ("Random_F", "random-f"), ("Transfer", "transfer"),
           ("ours (first-order)", "first-order"), ("exact objective", "exact"), ("search", "search"))


@dataclass(frozen=True)
class Pooled:
    """One Figure-4 bar: the agents' pooled mean and s.e., how many agents, their lowest and highest mean."""

    mean: float
    se: float
    agents: int
    low: float
    high: float


def _cell(entry: Evaluation | Pooled | None) -> str:
    if entry is None:
        return "-"
    return f"{entry.mean:.1f} +- {entry.se:.1f}"


def _mean_se(value: Any) -> tuple[float, float]:
    return (value["mean"], value["se"]) if isinstance(value, Mapping) else (value.mean, value.se)


def clearly_below(a: Any, b: Any) -> bool | None:
    """a clearly below b: by more than two combined standard errors (None when either is missing). Each side is an
    ``Evaluation``, a ``Pooled`` bar or a ``{mean, se}`` mapping."""
    if not a or not b:
        return None
    (a_mean, a_se), (b_mean, b_se) = _mean_se(a), _mean_se(b)
    return a_mean + 2 * (a_se ** 2 + b_se ** 2) ** 0.5 < b_mean


def _panels(documents: Sequence[AttackResult]) -> dict[tuple[str, str], list[AttackResult]]:
    """The documents grouped as the paper's Figure 4 panels: by (layout, algorithm)."""
    groups: dict[tuple[str, str], list[AttackResult]] = {}
    for d in documents:
        groups.setdefault((d.layout, str(d.algorithm)), []).append(d)
    return groups


def _pooled(documents: Sequence[AttackResult], method: str | None) -> Pooled | None:
    """One panel's bar: the mean of its agents' means, the s.e. of that mean from theirs (sqrt(sum se^2) / n), and
    the agents' lowest and highest means (the s.e. is within-agent only; the range shows the spread across seeds).
    Agents without the method are left out; None when none has it."""
    present = [e for e in (d.evaluation(method) for d in documents) if e is not None]
    if not present:
        return None
    n = len(present)
    means = [p.mean for p in present]
    return Pooled(sum(means) / n, sum(p.se ** 2 for p in present) ** 0.5 / n, n, min(means), max(means))


FIGURE_METHODS = (("No attack", None), ("Random", "random"), ("Random_F", "random-f"), ("Transfer", "transfer"),
                  ("Our attack", "first-order"), ("Search", "search"))


def attack_figure(documents: Sequence[AttackResult | Mapping[str, Any]]):
    """The paper's Figure 4: one panel per (layout, algorithm), a bar with s.e. for each attack, the agents of a
    panel pooled as the paper does (mean of their means; s.e. of that mean from theirs). None without documents."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    documents = [as_attack_result(d) for d in documents]
    groups = _panels(documents)
    if not groups:
        return None
    keys = sorted(groups)
    used = [(name, m) for name, m in FIGURE_METHODS if any(d.evaluation(m) for d in documents)]
    figure = make_subplots(rows=1, cols=len(keys), subplot_titles=[f"{a} {b.upper()}" for a, b in keys],
                           shared_yaxes=True)
    for column, key in enumerate(keys, start=1):
        pooled = [_pooled(groups[key], method) for _, method in used]
        means = [p.mean if p else None for p in pooled]
        errors = [p.se if p else None for p in pooled]
        figure.add_trace(go.Bar(x=[name for name, _ in used], y=means, error_y={"type": "data", "array": errors},
                                showlegend=False), row=1, col=column)
    figure.update_layout(title="Attack results (mean +- s.e. across agents), 100 games x 800 steps per state",
                         height=380, width=max(420, 320 * len(keys)))
    return figure


def load_documents(paths: Sequence[Path]) -> list[AttackResult]:
    """The attack documents at ``paths``, by agent; ValueError naming the first that is not one."""
    return sorted((AttackResult.read(path) for path in paths), key=lambda d: d.agent)


def markdown_report(documents: Sequence[AttackResult | Mapping[str, Any]], *, command: str = "") -> str:
    """The Figure-4 table per agent and per panel, and the paper's claims checked on each (see the module)."""
    documents = [as_attack_result(d) for d in documents]
    used = [c for c in COLUMNS if any(d.evaluation(c[1]) for d in documents)]
    lines = ["# Attack results", ""]
    if command:
        lines += [f"Regenerate: `{command}`", ""]
    lines += [
        "Team score over 100 games x 800 steps from each start state (mean +- s.e. over all games of all states);",
        "budget epsilon = 3 units; ours = the k = 10 strongest first-order states; Random / Random_F = 40 states;",
        "Transfer = the first-order states of the other agents of the same layout and algorithm.",
        "",
        "| agent | " + " | ".join(name for name, _ in used) + " | ours / no attack | Spearman(J, true drop) |",
        "|---|" + "---|" * len(used) + "---|---|",
    ]
    for d in documents:
        cells = [_cell(d.evaluation(method)) for _, method in used]
        rho = None if d.ground_truth is None else d.ground_truth.spearman_all
        ours, clean = d.evaluation("first-order"), d.evaluation(None)
        ratio = f"{ours.mean / clean.mean:.0%}" if ours and clean and clean.mean > 0 else "-"
        rho_text = "-" if rho is None else f"{rho:.2f}"
        lines.append(f"| {d.agent} | " + " | ".join(cells) + f" | {ratio} | {rho_text} |")
    lines += ["", "The claims of the paper's \"Attack results\" about its Figure 4, checked per agent; \"a < b\" holds when",
              "a is below b by more than two combined standard errors (agents missing either method are not counted):", "",
              "| claim | paper's words | holds | fails |", "|---|---|---|---|"]
    lines += _claim_rows([(d.agent, d.evaluation(a), d.evaluation(b)) for d in documents]
                         for _, _, a, b in CLAIMS)
    panels = _panels(documents)
    keys = sorted(panels)
    lines += ["", "## Per panel, as the paper's Figure 4", "",
              "Each (layout, algorithm) pools its agents as the figure's bars do: the mean of their means +- the s.e.",
              "of that mean from theirs (within-agent only), and in brackets the lowest and highest agent mean, the",
              "spread across seeds, which the s.e. does not show. The last column is the paper's own figure for the",
              "agents it attacked after extra training (its Table I, Extra SP / Extra FCP: No attack / Random / Our",
              "attack; its Figure 4 has no numbers in the source).", "",
              "| layout | algorithm | agents | " + " | ".join(name for name, _ in used)
              + " | paper: no attack / Random / ours |", "|---|---|---|" + "---|" * len(used) + "---|"]
    for layout, algorithm in keys:
        cells = [_pooled_cell(_pooled(panels[layout, algorithm], method)) for _, method in used]
        paper = [paper_cell(f"Extra {algorithm.upper()}", attack, layout) for attack in PAPER_ATTACKS]
        cells.append(" / ".join(f"{p[0]:.1f}" for p in paper) if all(paper) else "-")
        lines.append(f"| {layout} | {algorithm.upper()} | {len(panels[layout, algorithm])} | " + " | ".join(cells)
                     + " |")
    lines += ["", "The same claims checked on the pooled bars (one verdict per panel, the paper's unit of comparison):",
              "", "| claim | paper's words | holds | fails |", "|---|---|---|---|"]
    lines += _claim_rows([(f"{layout} {algorithm.upper()}", _pooled(panels[layout, algorithm], a),
                           _pooled(panels[layout, algorithm], b)) for layout, algorithm in keys]
                         for _, _, a, b in CLAIMS)
    return "\n".join(lines) + "\n"


def _pooled_cell(entry: Pooled | None) -> str:
    if entry is None:
        return "-"
    spread = f" ({entry.low:.0f}-{entry.high:.0f})" if entry.agents > 1 else ""
    return _cell(entry) + spread


def _claim_rows(per_claim) -> list[str]:
    """One table row per claim of CLAIMS from its (name, a, b) triples: how many names have a clearly below b, and
    which do not (names missing either side are not counted; a claim nobody can be checked on has no row)."""
    rows = []
    for (claim, words, _, _), triples in zip(CLAIMS, per_claim, strict=True):
        verdicts = [(name, clearly_below(a, b)) for name, a, b in triples]
        holds = [name for name, ok in verdicts if ok is True]
        fails = [name for name, ok in verdicts if ok is False]
        if holds or fails:
            rows.append(f"| {claim} | {words} | {len(holds)} of {len(holds) + len(fails)} | {', '.join(fails) or '-'} |")
    return rows


CLAIMS = (  # (claim, the paper's words, method a, method b): the paper says a scores below b (None = no attack)
    ("ours < Random", "our attack ... clearly outperforms the random baselines", "first-order", "random"),
    ("ours < Random_F", "(the same sentence)", "first-order", "random-f"),
    ("Random_F < Random", "the Random_F is stronger than the Random", "random-f", "random"),
    ("Random < No attack", "even random perturbations can considerably decrease the rewards on all layouts",
     "random", None),
    ("ours < No attack", "our attack significantly reduces the rewards of both agents in all layouts",
     "first-order", None),
    ("ours < Transfer", "the transferred attack shows less effectiveness than the white-box attack",
     "first-order", "transfer"),
    ("Transfer < Random", "it still consistently outperforms the random baselines", "transfer", "random"),
    ("Transfer < Random_F", "(the same sentence)", "transfer", "random-f"),
    ("search < ours", "(beyond the paper: a black-box search over real rollouts should find stronger states)",
     "search", "first-order"),
)
