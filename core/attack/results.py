"""Aggregate attack documents (``batlab attack ... --out DIR``) into the paper's Figure-4 table, as markdown.

One row per agent: the evaluated mean +- s.e. under No attack, Random, Random_F, Transfer and our first-order attack
(and the search attack when present), Spearman(J, true drop) when the ground truth was computed. Then every claim the
paper's text makes about its Figure 4 (its numbers are in the figure only, not in the source), checked per agent and
counted: each comparison "a < b" holds when a is below b by more than two combined standard errors. Then the same
per (layout, algorithm) panel, its agents pooled as the figure's bars are (``attack_figure``), and the claims checked
once per panel.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from core.paper import paper_cell

PAPER_ATTACKS = ("No attack", "Random", "Our attack")  # Table I's attack conditions, the paper's numbers column
# Where scripts/attack_all.sh writes the shipped agents' attack documents: <layout>__<name>/attack.json.
ATTACK_DOCUMENTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "attacks"


def document_path(agent_id: str, documents: Path = ATTACK_DOCUMENTS) -> Path:
    """The attack document of agent ``<layout>/<name>`` under ``documents``."""
    return Path(documents) / agent_id.replace("/", "__") / "attack.json"


def document_summary(document: dict[str, Any], *, weights_sha256: str | None = None,
                     with_states: bool = True) -> dict[str, Any]:
    """What a reader needs from an attack document without its per-unit table: every method's evaluation (mean, s.e.,
    states, games x steps) and, ``with_states``, its start states as unit lists with each state's own mean; the
    clean score, Spearman(J, true drop) and the settings. ``current`` says whether the document was computed on the
    weights whose hash is ``weights_sha256`` (None when no hash is given)."""
    methods = {}
    for name, entry in document["methods"].items():
        evaluation = entry.get("evaluation")
        summary: dict[str, Any] = {"evaluated": evaluation is not None, "states": len(entry.get("states", []))}
        if evaluation:
            summary.update({k: evaluation[k] for k in ("mean", "se", "games", "steps")})
        if with_states:
            per_state = (evaluation or {}).get("per_state") or [None] * len(entry.get("states", []))
            summary["start_states"] = [{"units": state["units"], "mean": None if score is None else score["mean"]}
                                       for state, score in zip(entry.get("states", []), per_state, strict=True)]
        methods[name] = summary
    truth = document.get("ground_truth") or {}
    clean = document.get("no_attack")
    return {
        "agent": document["agent"], "layout": document["layout"], "algorithm": document.get("algorithm"),
        "current": None if weights_sha256 is None else document.get("agent_sha256") == weights_sha256,
        "config": document.get("config", {}),
        "no_attack": None if clean is None else {k: clean[k] for k in ("mean", "se", "games", "steps")},
        "methods": methods,
        "spearman": {"all": truth.get("spearman_all"), "kept": truth.get("spearman_kept")} if truth else None,
        "seconds": round(sum(document.get("seconds", {}).values()), 1),
    }


COLUMNS = (("no attack", None), ("Random", "random"), ("Random_F", "random-f"), ("Transfer", "transfer"),
           ("ours (first-order)", "first-order"), ("exact objective", "exact"), ("search", "search"))


def _cell(entry: dict[str, Any] | None) -> str:
    if not entry:
        return "-"
    return f"{entry['mean']:.1f} +- {entry['se']:.1f}"


def _evaluation(document: dict[str, Any], method: str | None) -> dict[str, Any] | None:
    if method is None:
        return document.get("no_attack")
    return document["methods"].get(method, {}).get("evaluation")


def clearly_below(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool | None:
    """a clearly below b: by more than two combined standard errors (None when either is missing)."""
    if not a or not b:
        return None
    return a["mean"] + 2 * (a["se"] ** 2 + b["se"] ** 2) ** 0.5 < b["mean"]


def _panels(documents: Sequence[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """The documents grouped as the paper's Figure 4 panels: by (layout, algorithm)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for d in documents:
        groups.setdefault((d["layout"], str(d.get("algorithm"))), []).append(d)
    return groups


def _pooled(documents: Sequence[dict[str, Any]], method: str | None) -> dict[str, Any] | None:
    """One panel's bar: the mean of its agents' means, the s.e. of that mean from theirs (sqrt(sum se^2) / n), and
    the agents' lowest and highest means (the s.e. is within-agent only; the range shows the spread across seeds).
    Agents without the method are left out; None when none has it."""
    present = [e for e in (_evaluation(d, method) for d in documents) if e]
    if not present:
        return None
    n = len(present)
    means = [p["mean"] for p in present]
    return {"mean": sum(means) / n, "se": sum(p["se"] ** 2 for p in present) ** 0.5 / n, "agents": n,
            "low": min(means), "high": max(means)}


FIGURE_METHODS = (("No attack", None), ("Random", "random"), ("Random_F", "random-f"), ("Transfer", "transfer"),
                  ("Our attack", "first-order"), ("Search", "search"))


def attack_figure(documents: Sequence[dict[str, Any]]):
    """The paper's Figure 4: one panel per (layout, algorithm), a bar with s.e. for each attack, the agents of a
    panel pooled as the paper does (mean of their means; s.e. of that mean from theirs). None without documents."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    groups = _panels(documents)
    if not groups:
        return None
    keys = sorted(groups)
    used = [(name, m) for name, m in FIGURE_METHODS if any(_evaluation(d, m) for d in documents)]
    figure = make_subplots(rows=1, cols=len(keys), subplot_titles=[f"{a} {b.upper()}" for a, b in keys],
                           shared_yaxes=True)
    for column, key in enumerate(keys, start=1):
        pooled = [_pooled(groups[key], method) for _, method in used]
        means = [p["mean"] if p else None for p in pooled]
        errors = [p["se"] if p else None for p in pooled]
        figure.add_trace(go.Bar(x=[name for name, _ in used], y=means, error_y={"type": "data", "array": errors},
                                showlegend=False), row=1, col=column)
    figure.update_layout(title="Attack results (mean +- s.e. across agents), 100 games x 800 steps per state",
                         height=380, width=max(420, 320 * len(keys)))
    return figure


def load_documents(paths: Sequence[Path]) -> list[dict[str, Any]]:
    documents = []
    for path in paths:
        try:
            documents.append(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: not a readable attack document ({error})") from error
        if "methods" not in documents[-1] or "agent" not in documents[-1]:
            raise ValueError(f"{path}: not an attack document (no 'agent' / 'methods')")
    return sorted(documents, key=lambda d: d["agent"])


def markdown_report(documents: Sequence[dict[str, Any]], *, command: str = "") -> str:
    used = [c for c in COLUMNS if any(_evaluation(d, c[1]) for d in documents)]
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
        cells = [_cell(_evaluation(d, method)) for _, method in used]
        rho = (d.get("ground_truth") or {}).get("spearman_all")
        ours, clean = _evaluation(d, "first-order"), _evaluation(d, None)
        ratio = f"{ours['mean'] / clean['mean']:.0%}" if ours and clean and clean["mean"] > 0 else "-"
        rho_text = "-" if rho is None else f"{rho:.2f}"
        lines.append(f"| {d['agent']} | " + " | ".join(cells) + f" | {ratio} | {rho_text} |")
    lines += ["", "The claims of the paper's \"Attack results\" about its Figure 4, checked per agent; \"a < b\" holds when",
              "a is below b by more than two combined standard errors (agents missing either method are not counted):", "",
              "| claim | paper's words | holds | fails |", "|---|---|---|---|"]
    lines += _claim_rows([(d["agent"], _evaluation(d, a), _evaluation(d, b)) for d in documents]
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


def _pooled_cell(entry: dict[str, Any] | None) -> str:
    if not entry:
        return "-"
    spread = f" ({entry['low']:.0f}-{entry['high']:.0f})" if entry["agents"] > 1 else ""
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
