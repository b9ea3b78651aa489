"""Aggregate attack documents (``batlab attack ... --out DIR``) into the paper's Figure-4 table, as markdown.

One row per agent: the evaluated mean +- s.e. under No attack, Random, Random_F, Transfer and our first-order attack
(and the search attack when present), Spearman(J, true drop) when the ground truth was computed, then the paper's
ordering claim (ours < Random_F < Random < No attack) checked per agent, each comparison by more than two combined
standard errors.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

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


def _below(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool | None:
    """a clearly below b: by more than two combined standard errors (None when either is missing)."""
    if not a or not b:
        return None
    return a["mean"] + 2 * (a["se"] ** 2 + b["se"] ** 2) ** 0.5 < b["mean"]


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
        "| agent | " + " | ".join(name for name, _ in used) + " | Spearman(J, true drop) |",
        "|---|" + "---|" * len(used) + "---|",
    ]
    checks = []
    for d in documents:
        cells = [_cell(_evaluation(d, method)) for _, method in used]
        truth = d.get("ground_truth") or {}
        rho = truth.get("spearman_all")
        lines.append(f"| {d['agent']} | " + " | ".join(cells) + f" | {'-' if rho is None else f'{rho:.2f}'} |")
        ours, rf, rnd, clean = (_evaluation(d, m) for m in ("first-order", "random-f", "random", None))
        parts = [("ours < Random_F", _below(ours, rf)), ("Random_F < Random", _below(rf, rnd)),
                 ("Random < No attack", _below(rnd, clean)), ("ours < Random", _below(ours, rnd))]
        verdicts = [f"{name}: {'holds' if ok else 'fails'}" for name, ok in parts if ok is not None]
        if verdicts:
            checks.append(f"- {d['agent']}: " + "; ".join(verdicts))
    lines += ["", "The paper's ordering (our attack < Random_F < Random < No attack), per agent, each step by more",
              "than two combined standard errors:", ""] + checks
    return "\n".join(lines) + "\n"
