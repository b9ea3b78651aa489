"""Table I from measured agents: the cells of one attack document, agents pooled per method and layout, the markdown
table with our numbers beside the paper's, and the figure.

Which agents have a row: every defended agent, and the originals that a defended agent started from (its
``parent``), not every seed: Figure 4 has the others, and BAT's clean score is compared with the agent it started
from. Several agents (seeds) of one method and layout are pooled as the paper does (it averages over agents): the
mean of their means, with s.e. sqrt(sum se^2) / n.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

from core.attack.document import AttackResult, as_attack_result
from core.defense.claims import ATTACKS, METHOD_ALGORITHMS, ORIGINALS, claims, disagreements, fmt, no_states
from core.defense.strongest import has_strongest, pool_strongest, strongest_paragraphs, strongest_row
from core.errors import Refused
from core.paper import paper_cell
from core.sim.layouts import PAPER_LAYOUTS

Measured = dict[str, dict[str, list[tuple[str, dict[str, Any]]]]]  # method -> layout -> [(agent id, cells)]


def document_cells(document: AttackResult | Mapping[str, Any]) -> dict[str, Any]:
    """An attack document's three cells ({mean, se}). A method that found no state to evaluate (the engine's
    ``no_state``, e.g. every unit dropped by the frequency filter) leaves its cell None, its reason under
    ``no_state``: there is no attacked score to report, and the clean score is not put in its place."""
    result = as_attack_result(document)
    if result.no_attack is None:
        raise Refused(f"the attack document of {result.agent} has no evaluation of the clean start")
    cells: dict[str, Any] = {"No attack": {"mean": result.no_attack.mean, "se": result.no_attack.se}}
    why: dict[str, str] = {}
    for attack, method in (("Random", "random"), ("Our attack", "first-order")):
        entry = result.methods.get(method)
        if entry is None or (entry.no_state is None and entry.evaluation is None):
            raise Refused(f"the attack document of {result.agent} has no evaluated {method!r} method")
        if entry.no_state is not None:
            cells[attack], why[attack] = None, entry.no_state
        else:
            cells[attack] = {"mean": entry.evaluation.mean, "se": entry.evaluation.se}
    return {**cells, "no_state": why} if why else cells


def table_method(algorithm: str | None) -> str | None:
    """The Table-I row of an agent's sidecar algorithm (``bat_sp`` -> ``BAT+SP``), None when it has none."""
    return {v: k for k, v in METHOD_ALGORITHMS.items()}.get(algorithm)


def table_agents(listed: Sequence[dict[str, Any]], layouts: Sequence[str], agents: Collection[str] | None = None
                 ) -> list[tuple[dict[str, Any], str]]:
    """(agent, Table-I method) of every ``list_agents`` entry with a row in the table of ``layouts``: defended agents,
    and originals that are a defended agent's parent (any agent named in ``agents``, when given, and only those)."""
    parents = {a.get("parent") for a in listed if a.get("defense")}
    chosen = []
    for agent in listed:
        method = table_method(agent.get("algorithm"))
        if method is None or agent.get("layout") not in layouts:
            continue
        if agents is not None and agent["id"] not in agents:
            continue
        if agents is None and method in ORIGINALS and agent["id"] not in parents:
            continue  # an original row holds the defended agents' parents (module docstring)
        chosen.append((agent, method))
    return chosen


def pool(measured: Measured) -> dict[str, dict[str, dict[str, Any]]]:
    """measured[method][layout] = [(agent id, cells), ...] -> results[method][layout], agents pooled."""
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for method, per_layout in measured.items():
        for layout, entries in per_layout.items():
            n = len(entries)
            pooled: dict[str, Any] = {"agents": [agent_id for agent_id, _ in entries]}
            for attack in ATTACKS:
                why = [f"{agent_id}: {e['no_state'][attack]}" for agent_id, e in entries
                       if attack in e.get("no_state", {})]
                if why:  # an agent without this cell: the pool has none either (not the others' mean alone)
                    pooled[attack] = None
                    pooled.setdefault("no_state", {})[attack] = why
                    continue
                pooled[attack] = {"mean": sum(e[attack]["mean"] for _, e in entries) / n,
                                  "se": sum(e[attack]["se"] ** 2 for _, e in entries) ** 0.5 / n}
            pooled.update(pool_strongest(entries))
            results.setdefault(method, {})[layout] = pooled
    return results


def _rows(results, layouts: Sequence[str]) -> list[str]:
    lines = ["| method | attack | " + " | ".join(layouts) + " |", "|---|---|" + "---|" * len(layouts)]
    strongest = has_strongest(results)
    for method in METHOD_ALGORITHMS:
        for attack in ATTACKS:
            cells = []
            for layout in layouts:
                entry = results.get(method, {}).get(layout, {})
                paper = paper_cell(method, attack, layout)
                theirs = f"{paper[0]:.1f} +- {paper[1]:.1f}" if paper else "-"
                ours = "no state" if attack in entry.get("no_state", {}) else fmt(entry.get(attack))
                cells.append(f"{ours} / {theirs}")
            lines.append(f"| {method} | {attack} | " + " | ".join(cells) + " |")
        if strongest:
            lines.append(strongest_row(results, method, layouts))
    return lines


def markdown(results, *, layouts: Sequence[str] = PAPER_LAYOUTS, command: str = "") -> str:
    """Table I (ours / the paper's in each cell), the agents measured, the claims and where the verdicts differ."""
    lines = ["# Defense results (the paper's Table I)", ""]
    if command:
        lines += [f"Regenerate: `{command}`", ""]
    lines += [("Team score, 100 games x 800 steps from each start state, mean +- s.e. over all games of all states. "
               "Random: 40 random 3-unit states; Our attack: the 10 strongest first-order states computed against "
               "that agent itself. Each cell: ours / the paper's. The original rows (SP, FCP) hold the agents that "
               "were defended (the defended agents' parents)."), ""]
    if has_strongest(results):
        lines += [("Strongest attack (beyond the paper, which has no such row): the 10 states of batlab's strongest "
                   "attack (core/attack/strongest.py: cheap scores propose units, races of real games decide), "
                   "computed against that agent itself, white-box, with the same budget epsilon = 3; pending where "
                   "an agent has no strongest-attack document yet."), ""]
    lines += _rows(results, layouts)
    empty = [f"{method} on {layout}, {attack} ({'; '.join(why)})"
             for attack in ATTACKS for layout, method, why in no_states(results, layouts, attack)]
    if empty:
        lines += ["", "No state: the attack found no state to evaluate, so the cell is empty: " + "; ".join(empty)]
    agents = sorted(a for per_layout in results.values() for e in per_layout.values() for a in e["agents"])
    lines += ["", "Agents measured: " + (", ".join(agents) or "none"), "", "## Claims", ""] + claims(results, layouts)
    lines += ["", "## Where our reproduction disagrees with the paper", "",
              ("Each claim decided again on the paper's own Table I, over the same baselines as ours (its verdict on "
               "the clean score compares BAT with its Extra SP / Extra FCP row: it has no row for the original "
               "agents). Its grids for every layout but coordination_ring differ from ours (ours are "
               "reconstructions), so on those layouts compare the verdicts, not the scores."), ""]
    lines += disagreements(results, layouts)
    if has_strongest(results):
        lines += [""] + strongest_paragraphs(results, layouts)
    return "\n".join(lines) + "\n"


def figure(results, *, layouts: Sequence[str] = PAPER_LAYOUTS):
    """Grouped bars (one panel per attack) of every method's score per layout, with s.e. error bars."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=len(ATTACKS), subplot_titles=ATTACKS, shared_yaxes=True)
    for method in METHOD_ALGORITHMS:
        for column, attack in enumerate(ATTACKS, start=1):
            entries = [results.get(method, {}).get(layout, {}).get(attack) for layout in layouts]
            if not any(entries):
                continue
            fig.add_trace(go.Bar(name=method, x=list(layouts), y=[e["mean"] if e else None for e in entries],
                                 error_y={"type": "data", "array": [e["se"] if e else 0 for e in entries]},
                                 legendgroup=method, showlegend=column == 1), row=1, col=column)
    fig.update_layout(barmode="group", height=450, width=1500, title="Defense results (team score, 100 x 800)")
    return fig
