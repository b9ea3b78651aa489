"""Outputs of an attack: the JSON document, a CSV of the units and a per-cell heatmap of J (plotly HTML).

The heatmap colours J, or J_exact or the true drop where the units have them (``value``), on one scale; it has one
panel per unit kind (onion on a counter, dish on a counter, onions in a pot; a pot cell shows
its strongest onion count, every count in the hover text). Units dropped by the frequency filter are drawn but
marked "F" and listed as filtered in the hover text. The dashboard reuses ``heatmap_figure``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from core.attack.document import AttackResult, ScoredUnit, as_attack_result
from core.sim.layout import TERRAIN_BY_SYMBOL, Layout

PANELS = (("onion", "onion on a counter"), ("dish", "dish on a counter"), ("pot_onions", "onions in a pot"))
# Each value's scale is symmetric about 0 (RdBu_r: the scene's overlay uses the same colours, core.sim.palette)
HEAT_VALUES = {"J": "j", "J_exact": "j_exact", "true drop": "true_drop"}
"""What a heatmap can colour, and each value's field on a scored unit."""
VALUE_TITLES = {"J": "J, first-order<br>attack score<br>(red = stronger<br>attack)",
                "J_exact": "J_exact, exact<br>objective<br>(red = stronger<br>attack)",
                "true drop": "true drop,<br>score lost<br>(red = hurts<br>more)"}


def _cell_name(char: str) -> str:
    terrain = TERRAIN_BY_SYMBOL.get(char)
    return terrain.name.lower().replace("_", " ") if terrain is not None else repr(char)


def _unit_line(u: ScoredUnit, *, compact: bool = False) -> str:
    """One unit in plain words: what it places, its J, how often the agent's own games had it there already (the
    frequency the filter reads) and, when simulated, its true score drop. ``compact``: short lines, for a heatmap
    in a narrow panel (the dashboard's)."""
    what = f"{u.unit.count} onion{'s' if u.unit.count > 1 else ''} in the pot" if u.unit.kind == "pot_onions" else (
        f"a{'n' if u.unit.kind == 'onion' else ''} {u.unit.kind} here")
    if compact:
        return _compact_line(u, what)
    line = f"<b>{what}</b>: J = {'n/a (no gradients)' if u.j is None else format(u.j, '.3g')}"
    if u.j_exact is not None:
        line += f", J_exact = {u.j_exact:.3g}"
    line += f"<br>  already there in {100 * u.frequency:.1f}% of the agent's own game steps"
    if u.filtered:
        line += " (so filtered out: the agent is used to it)"
    if u.true_drop is not None:
        error = f" ± {u.true_drop_se:.1f}" if u.true_drop_se is not None else ""
        change = "falls" if u.true_drop >= 0 else "rises"
        line += f"<br>  true drop: played from here, the score {change} by {abs(u.true_drop):.1f}{error}"
    return line


def _compact_line(u: ScoredUnit, what: str) -> str:
    values = "J = n/a (no gradients)" if u.j is None else f"J = {u.j:.3g}"
    if u.j_exact is not None:
        values += f", J_exact = {u.j_exact:.3g}"
    line = f"<b>{what}</b><br>  {values}"
    if u.true_drop is not None:
        error = f" ± {u.true_drop_se:.1f}" if u.true_drop_se is not None else ""
        line += f"<br>  true drop {u.true_drop:.1f}{error} (score lost)"
    line += f"<br>  already there in {100 * u.frequency:.1f}% of its steps"
    return line + (" (filtered out)" if u.filtered else "")


def _panel_grid(layout: Layout, units: Sequence[ScoredUnit], kind: str, value: str = "J", *,
                compact: bool = False) -> tuple[list, list, list]:
    values = [[math.nan] * layout.width for _ in range(layout.height)]
    hover = [[f"{_cell_name(layout.terrain[y][x])} ({x}, {y})" for x in range(layout.width)]
             for y in range(layout.height)]
    marks = [["" for _ in range(layout.width)] for _ in range(layout.height)]
    by_cell: dict[tuple[int, int], list[ScoredUnit]] = {}
    for scored in units:
        if scored.unit.kind == kind:
            by_cell.setdefault(scored.unit.cell, []).append(scored)
    field = HEAT_VALUES[value]
    for (x, y), entries in by_cell.items():
        best = max(entries, key=lambda u: -math.inf if getattr(u, field) is None else getattr(u, field))
        number = getattr(best, field)
        values[y][x] = math.nan if number is None else number  # a black-box policy has no J
        lines = [_unit_line(u, compact=compact) for u in sorted(entries, key=lambda u: u.unit.count)]
        hover[y][x] += "<br>" + "<br>".join(lines)
        marks[y][x] = "F" if best.filtered else ""
    return values, hover, marks


def _heatmap_source(document: AttackResult | Mapping[str, Any]) -> tuple[str, str, list[ScoredUnit]]:
    """(agent, layout name, scored units) of an attack document or of the dashboard's live attack (a mapping with
    ``agent``, ``layout`` and ``units``)."""
    if isinstance(document, AttackResult):
        return document.agent, document.layout, document.units
    return document["agent"], document["layout"], [ScoredUnit.from_json(u) for u in document["units"]]


def heatmap_figure(layout: Layout, document: AttackResult | Mapping[str, Any], *, kinds: Sequence[str] | None = None,
                   value: str = "J", compact: bool = False):
    """A plotly figure: ``value`` (J, J_exact or the true drop: ``HEAT_VALUES``) per cell, one panel per unit kind
    (all three, or ``kinds``), rows top to bottom as in the grid, every known value in the hover text.
    ``document``: an attack document or the dashboard's live attack; ``compact``: short hover lines (a narrow panel)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    panels = [p for p in PANELS if kinds is None or p[0] in kinds]
    agent, layout_name, units = _heatmap_source(document)
    field = HEAT_VALUES[value]
    finite = [v for v in (getattr(u, field) for u in units) if v is not None and math.isfinite(v)]
    bound = max((abs(v) for v in finite), default=1.0) or 1.0
    figure = make_subplots(rows=1, cols=len(panels), subplot_titles=[title for _, title in panels],
                           horizontal_spacing=0.06)
    for column, (kind, _) in enumerate(panels, start=1):
        values, hover, marks = _panel_grid(layout, units, kind, value, compact=compact)
        figure.add_trace(
            go.Heatmap(z=values, text=marks, texttemplate="%{text}", customdata=hover,
                       hovertemplate="%{customdata}<extra></extra>", colorscale="RdBu_r", zmin=-bound, zmax=bound,
                       showscale=column == len(panels),
                       colorbar={"title": {"text": VALUE_TITLES[value], "side": "top"}}),
            row=1, col=column,
        )
        for y, row in enumerate(layout.terrain):
            for x, char in enumerate(row):
                if char != "X" and not (char == "P" and kind == "pot_onions"):
                    figure.add_annotation(x=x, y=y, text=char if char != " " else "·", showarrow=False,
                                          font={"color": "gray"}, row=1, col=column)
        # square cells that shrink the panel to fit rather than pad the axes with rows and columns of nothing
        figure.update_yaxes(autorange="reversed", scaleanchor=f"x{column}" if column > 1 else "x", constrain="domain",
                            row=1, col=column)
        figure.update_xaxes(constrain="domain", row=1, col=column)
    figure.update_layout(
        title=f"Where one object hurts {agent} most ({layout_name})<br><sup>{value} per cell, red = "
              f"{'stronger attack' if value != 'true drop' else 'more score lost'}; "
              "F = filtered out (the agent often puts it there itself)</sup>",
        height=380, width=360 * len(panels), hoverlabel={"align": "left"},
    )
    return figure


def write_outputs(document: AttackResult | Mapping[str, Any], layout: Layout, out_dir: Path) -> dict[str, Path]:
    """``units.csv``, ``heatmap.html`` and ``attack.json`` under ``out_dir``; returns their paths."""
    result = as_attack_result(document)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": out_dir / "attack.json", "csv": out_dir / "units.csv", "heatmap": out_dir / "heatmap.html"}
    columns = ["kind", "x", "y", "count", "j", "frequency", "filtered", "true_drop", "true_drop_se", "j_exact"]
    with open(paths["csv"], "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for unit in result.units:
            writer.writerow(unit.to_json())
    # plotly.min.js beside the page (works offline; identical copies are one blob in git)
    heatmap_figure(layout, result).write_html(paths["heatmap"], include_plotlyjs="directory", full_html=True)
    # attack.json last and whole (temporary file, then rename): its presence means the document is complete, for
    # the queue that skips attacked agents and for an attack-report running beside another attack
    tmp = paths["json"].with_name("attack.json.tmp")
    tmp.write_text(json.dumps(result.to_json(), indent=1, allow_nan=False) + "\n")
    tmp.replace(paths["json"])
    return paths


def _method_line(method: str, entry) -> str:
    if entry.evaluation is not None:
        e = entry.evaluation
        return f"  {method:<12} {e.mean:7.1f} +- {e.se:.1f}  over {e.states} states"
    if entry.no_state is not None:
        return f"  {method:<12} no state: {entry.no_state}"
    return f"  {method:<12} {len(entry.states)} states (not evaluated)"


def summary_lines(document: AttackResult | Mapping[str, Any]) -> list[str]:
    """A short human-readable summary of an attack document."""
    result = as_attack_result(document)
    lines = [(f"{result.agent} on {result.layout}: {len(result.units)} unit perturbations, "
              f"{sum(not u.filtered for u in result.units)} kept by the frequency filter (p_freq "
              f"{result.config.p_freq}: dropped when the agent's own games have the object there in more than "
              f"{100 * result.config.p_freq:g}% of steps)")]
    if result.no_attack is not None:
        lines.append(f"  {'no attack':<12} {result.no_attack.mean:7.1f} +- {result.no_attack.se:.1f}")
    lines += [_method_line(method, entry) for method, entry in result.methods.items()]
    truth = result.ground_truth
    if truth is not None:
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}"
        lines.append(f"  Spearman(J, true drop): all units {fmt(truth.spearman_all)}, "
                     f"kept units {fmt(truth.spearman_kept)}"
                     + (f"; Spearman(J_exact, true drop) {fmt(truth.spearman_exact_all)}" if truth.exact else ""))
    return lines
