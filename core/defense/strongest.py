"""Table I under the strongest attack: its pooled row and, in plain words, whether each defense's robustness holds.

The strongest attack (``core.attack.strongest``) is computed against each agent itself, white-box, with the same
budget epsilon = 3 as Our attack; its cells come from the agents' strongest-attack documents. An agent without one
leaves its pool's cell pending (never the other agents' mean alone). A defense "holds" against an attack where its
score under it stays clearly above (two combined standard errors) the score of the agent it started from under the
same attack; "BAT beats every baseline" is decided as the paper's claim is, on the strongest row instead of ours.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from core.attack.results import clearly_below
from core.defense.claims import BASELINES, METHOD_ALGORITHMS, fmt

STRONGEST = "Strongest attack"
BATS = (("BAT+SP", "SP (original)"), ("BAT+FCP", "FCP (original)"))
FINE_TUNED = ("Extra SP", "Extra FCP", "Div. Start")
"""The baselines that start from an original agent (RADIAL-PPO trains from scratch: it has none to stay above)."""


def pool_strongest(entries: Sequence[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """The pooled strongest cell of one method and layout (the mean of the agents' means, s.e. sqrt(sum se^2) / n),
    or ``{"pending": [agents without one]}``; empty when no agent was asked for it."""
    asked = [(agent, cells) for agent, cells in entries if STRONGEST in cells]
    if not asked:
        return {}
    pending = [agent for agent, cells in asked if cells[STRONGEST] is None]
    if pending:
        return {STRONGEST: None, "pending": pending}
    n = len(asked)
    return {STRONGEST: {"mean": sum(c[STRONGEST]["mean"] for _, c in asked) / n,
                        "se": sum(c[STRONGEST]["se"] ** 2 for _, c in asked) ** 0.5 / n}}


def strongest_row(results, method: str, layouts: Sequence[str]) -> str:
    """The method's "Strongest attack" row: ours / the paper's (it has none)."""
    cells = []
    for layout in layouts:
        entry = results.get(method, {}).get(layout, {})
        ours = "pending" if entry.get("pending") else fmt(entry.get(STRONGEST))
        cells.append(f"{ours} / -")
    return f"| {method} | {STRONGEST} | " + " | ".join(cells) + " |"


def has_strongest(results) -> bool:
    return any(STRONGEST in e or "pending" in e for per_layout in results.values() for e in per_layout.values())


def _cell(results, method: str, layout: str, attack: str) -> dict[str, float] | None:
    return results.get(method, {}).get(layout, {}).get(attack)


def _kept(results, method: str, layouts: Sequence[str], attack: str) -> tuple[float, int] | None:
    """The mean share of its clean score a method keeps under ``attack`` over the layouts where both are measured."""
    shares = [a["mean"] / c["mean"] for layout in layouts
              if (a := _cell(results, method, layout, attack)) and (c := _cell(results, method, layout, "No attack"))
              and c["mean"] > 0]
    return (sum(shares) / len(shares), len(shares)) if shares else None


def _beats_baselines(results, bat: str, layout: str, attack: str) -> bool | None:
    present = [b for b in BASELINES if _cell(results, b, layout, attack)]
    mine = _cell(results, bat, layout, attack)
    if not mine or not present:
        return None
    return all(clearly_below(_cell(results, b, layout, attack), mine) for b in present)


def _holds(results, method: str, original: str, layout: str, attack: str) -> bool | None:
    """The defended agent clearly above its original under ``attack``."""
    mine, theirs = _cell(results, method, layout, attack), _cell(results, original, layout, attack)
    return None if not mine or not theirs else bool(clearly_below(theirs, mine))


def _count(verdicts: list[bool | None]) -> str:
    decided = [v for v in verdicts if v is not None]
    return f"{sum(decided)} of {len(decided)}"


def strongest_paragraphs(results, layouts: Sequence[str]) -> list[str]:
    """The plain-words verdicts under the strongest attack beside those under our attack, and what is pending."""
    lines = ["## Under the strongest attack", ""]
    kept = []
    for method in METHOD_ALGORITHMS:
        ours, strong = _kept(results, method, layouts, "Our attack"), _kept(results, method, layouts, STRONGEST)
        if strong:
            before = f"{ours[0]:.0%} under our attack" if ours else "no cell under our attack"
            kept.append(f"{method} {strong[0]:.0%} ({before}; {strong[1]} layouts)")
    if kept:
        lines.append("Share of its clean score each method keeps, averaged over the layouts measured: "
                     + "; ".join(kept) + ".")
        lines.append("")
    for bat, original in BATS:
        beats = [_beats_baselines(results, bat, layout, STRONGEST) for layout in layouts]
        beats_ours = [_beats_baselines(results, bat, layout, "Our attack") for layout in layouts]
        above = [_holds(results, bat, original, layout, STRONGEST) for layout in layouts]
        lines.append(f"- {bat} beats every baseline under the strongest attack on {_count(beats)} layouts (under our "
                     f"attack: {_count(beats_ours)}); it stays clearly above its original agent under the strongest "
                     f"attack on {_count(above)}.")
    for method in FINE_TUNED:
        original = "FCP (original)" if "FCP" in method else "SP (original)"
        above = [_holds(results, method, original, layout, STRONGEST) for layout in layouts]
        if any(v is not None for v in above):
            lines.append(f"- {method} stays clearly above its original agent under the strongest attack on "
                         f"{_count(above)} layouts.")
    pending = sorted({a for per_layout in results.values() for e in per_layout.values() for a in e.get("pending", ())})
    if pending:
        lines += ["", ("Pending (no strongest-attack document yet, so their pools' cells are empty): "
                       f"{', '.join(pending)}.")]
    return lines
