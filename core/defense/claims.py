"""The paper's claims about Table I, checked on our numbers and on the paper's own: pass / fail lines and the claims
where the two verdicts differ.

The claims: BAT beats every baseline under our attack on every layout; BAT's clean score is at least its original
agent's; Diversified Start is the strongest baseline under our attack. As in the attack report, "a beats b" holds
when a is above b by more than two combined standard errors (``clearly_below``); "at least" and "strongest" fail only
when clearly below. ``results[method][layout][attack]`` is ``{mean, se}`` (``core.defense.table.pool``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from core.attack.results import clearly_below
from core.paper import paper_cell

ATTACKS = ("No attack", "Random", "Our attack")
# Table I's rows: table method -> the algorithm recorded in the agent's sidecar.
METHOD_ALGORITHMS = {
    "SP (original)": "sp", "FCP (original)": "fcp", "Extra SP": "extra_sp", "Extra FCP": "extra_fcp",
    "RADIAL": "radial_sp", "Div. Start": "divstart_sp", "BAT+SP": "bat_sp", "BAT+FCP": "bat_fcp",
}
BASELINES = ("Extra SP", "Extra FCP", "RADIAL", "Div. Start")
ORIGINALS = ("SP (original)", "FCP (original)")
# The paper's Table I has no rows for the original agents; its verdict on "BAT's clean score is at least the
# original's" compares BAT with the agent it would otherwise ship, the same agent trained on (Extra SP / Extra FCP).
PAPER_ORIGINALS = {"SP (original)": "Extra SP", "FCP (original)": "Extra FCP"}

Cell = Callable[[str, str], dict[str, float] | None]  # (method, attack) -> {mean, se} of one layout, or None


def fmt(entry: dict[str, float] | None) -> str:
    """A cell as ``mean +- se`` (``-`` when there is none)."""
    return "-" if not entry else f"{entry['mean']:.1f} +- {entry['se']:.1f}"


def _vs(a: dict[str, float], b: dict[str, float]) -> str:
    return f"{fmt(a)} vs {fmt(b)}"


def _checks(cell: Cell, baselines: Sequence[str]) -> list[tuple[str, str, bool]]:
    """(claim, its numbers, holds) of the paper's claims on one layout, for the BAT rows and ``baselines`` that
    ``cell`` has."""
    out = []
    present = [b for b in baselines if cell(b, "Our attack")]
    for bat, original in (("BAT+SP", "SP (original)"), ("BAT+FCP", "FCP (original)")):
        attacked = cell(bat, "Our attack")
        if not attacked:
            continue
        if present:
            ok = all(clearly_below(cell(b, "Our attack"), attacked) for b in present)
            detail = "; ".join(f"{b} {_vs(attacked, cell(b, 'Our attack'))}" for b in present)
            out.append((f"{bat} beats every baseline under our attack", detail, ok))
        clean_bat, clean_orig = cell(bat, "No attack"), cell(original, "No attack")
        if clean_bat and clean_orig:
            out.append((f"{bat}'s clean score is at least its original's", _vs(clean_bat, clean_orig),
                        not clearly_below(clean_bat, clean_orig)))
    if len(present) > 1 and cell("Div. Start", "Our attack"):
        ok = not any(clearly_below(cell("Div. Start", "Our attack"), cell(b, "Our attack")) for b in present)
        detail = "; ".join(f"{b} {fmt(cell(b, 'Our attack'))}" for b in present)
        out.append(("Diversified Start is the strongest baseline under our attack", detail, ok))
    return out


def _paper_cell(layout: str) -> Cell:
    def cell(method: str, attack: str) -> dict[str, float] | None:
        found = paper_cell(PAPER_ORIGINALS.get(method, method), attack, layout)
        return {"mean": found[0], "se": found[1]} if found else None

    return cell


def claim_verdicts(results, layouts: Sequence[str]) -> list[dict[str, Any]]:
    """Every claim checked on our numbers, each with the paper's verdict on its own numbers for the same claim over
    the same baselines (None where the paper has no such cells, e.g. a layout it did not use)."""
    verdicts = []
    for layout in layouts:
        def ours(method: str, attack: str, layout: str = layout) -> dict[str, float] | None:
            return results.get(method, {}).get(layout, {}).get(attack)

        baselines = [b for b in BASELINES if ours(b, "Our attack")]
        theirs = {claim: (detail, ok) for claim, detail, ok in _checks(_paper_cell(layout), baselines)}
        for claim, detail, ok in _checks(ours, baselines):
            paper_detail, paper_ok = theirs.get(claim, (None, None))
            verdicts.append({"layout": layout, "claim": claim, "detail": detail, "holds": ok,
                             "paper_detail": paper_detail, "paper_holds": paper_ok})
    return verdicts


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def claims(results, layouts: Sequence[str]) -> list[str]:
    """The paper's claims per layout as PASS / FAIL lines (ours), each followed by the paper's verdict on its own
    numbers where it has them."""
    lines = []
    for v in claim_verdicts(results, layouts):
        paper = "" if v["paper_holds"] is None else f" (on the paper's own numbers: {_verdict(v['paper_holds'])})"
        lines.append(f"- {v['layout']}: {v['claim']} ({v['detail']}): {_verdict(v['holds'])}{paper}")
    if not lines:
        return ["- no defended agents were found, so no claim could be checked"]
    for layout, method, why in no_states(results, layouts, "Our attack"):
        lines.append(f"- {layout}: {method} has no Our-attack cell, so these claims leave it out "
                     f"(and so do the paper's verdicts beside them): {'; '.join(why)}")
    return lines


def no_states(results, layouts: Sequence[str], attack: str) -> list[tuple[str, str, list[str]]]:
    """(layout, method, reasons) of every cell of ``attack`` left empty because the attack found no state."""
    return [(layout, method, results[method][layout]["no_state"][attack])
            for layout in layouts for method in METHOD_ALGORITHMS
            if attack in results.get(method, {}).get(layout, {}).get("no_state", {})]


def disagreements(results, layouts: Sequence[str]) -> list[str]:
    """A summary line (how many claims hold on ours and on the paper's numbers) and one line per claim whose verdict
    on our numbers differs from the paper's on its own."""
    verdicts = [v for v in claim_verdicts(results, layouts) if v["paper_holds"] is not None]
    if not verdicts:
        return ["- no claim could be compared with the paper's numbers"]
    holds, paper_holds = sum(v["holds"] for v in verdicts), sum(v["paper_holds"] for v in verdicts)
    differ = sum(v["holds"] != v["paper_holds"] for v in verdicts)
    lines = [(f"- Of the {len(verdicts)} claims the paper's numbers also decide, {holds} hold on ours and "
              f"{paper_holds} on the paper's; the verdicts differ on {differ}{':' if differ else '.'}")]
    for v in verdicts:
        if v["holds"] != v["paper_holds"]:
            lines.append(f"- {v['layout']}: {v['claim']}: ours {_verdict(v['holds'])} ({v['detail']}); the paper "
                         f"{_verdict(v['paper_holds'])} ({v['paper_detail']})")
    return lines
