"""Reproduce the paper's Table I: every defended agent and its original under No attack, Random and Our attack.

For each agent the attack is computed against that agent itself (white-box): ``run_attack`` with the first-order
and random methods, each state evaluated with the protocol. Rows are grouped as the paper's table (method x attack)
with the layouts as columns, our mean +- s.e. beside the paper's. The original rows (SP, FCP) hold the agents that
were defended (each defended agent's ``parent``), not every seed: Figure 4 has the others, and BAT's clean score is
compared with the agent it started from. The claims the paper makes are checked and
written as pass / fail lines: BAT beats every baseline under our attack on every layout; BAT's clean score is at
least its original agent's; Diversified Start is the strongest baseline under our attack. Each claim is also decided
on the paper's own Table I (same rule, same baselines), and the claims where the two verdicts differ are listed: where
our reproduction disagrees with the paper, told apart from where the paper's own numbers do not bear its claim.

An agent that ``scripts/attack_all.sh`` has already attacked (docs/results/attacks/<layout>__<name>/attack.json, the
same weights and the same attack and evaluation settings) is read from that document instead of attacked again: the
same computation (the Random states are drawn first from the same seed in both), so Table I's original-agent rows
and Figure 4 agree, and the table does not redo hours of work.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Callable, Collection, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from core.agents.checkpoint import CHECKPOINT_ROOT, list_agents
from core.attack.engine import AttackConfig, run_attack
from core.attack.results import ATTACK_DOCUMENTS, clearly_below, document_path
from core.paper import paper_cell
from core.sim.layouts import PAPER_LAYOUTS

ATTACKS = ("No attack", "Random", "Our attack")
# Our rows: table method -> the algorithm recorded in the agent's sidecar.
METHOD_ALGORITHMS = {
    "SP (original)": "sp", "FCP (original)": "fcp", "Extra SP": "extra_sp", "Extra FCP": "extra_fcp",
    "RADIAL": "radial_sp", "Div. Start": "divstart_sp", "BAT+SP": "bat_sp", "BAT+FCP": "bat_fcp",
}
BASELINES = ("Extra SP", "Extra FCP", "RADIAL", "Div. Start")
ORIGINALS = ("SP (original)", "FCP (original)")
# Settings that change nothing in No attack, Random and Our attack (only the ground truth and the search attack).
_IRRELEVANT = ("ground_truth_games", "search_games", "search_beam")


def _cells(document: dict[str, Any]) -> dict[str, Any]:
    """An attack document's three cells ({mean, se}). A method that found no state to evaluate (the engine's
    ``no_state``, e.g. every unit dropped by the frequency filter) leaves its cell None, its reason under
    ``no_state``: there is no attacked score to report, and the clean score is not put in its place."""
    def pick(e: dict[str, Any]) -> dict[str, float]:
        return {"mean": e["mean"], "se": e["se"]}

    cells: dict[str, Any] = {"No attack": pick(document["no_attack"])}
    why: dict[str, str] = {}
    for attack, method in (("Random", "random"), ("Our attack", "first-order")):
        entry = document["methods"][method]
        if "no_state" in entry:
            cells[attack], why[attack] = None, entry["no_state"]
        else:
            cells[attack] = pick(entry["evaluation"])
    return {**cells, "no_state": why} if why else cells


def measure(agent_id: str, config: AttackConfig, *, root: Path = CHECKPOINT_ROOT) -> dict[str, Any]:
    """No attack, Random and Our attack (white-box first-order on this agent) for one agent."""
    return _cells(run_attack(agent_id, config, methods=("first-order", "random"), root=root).to_json())


def from_attack_document(agent: dict[str, Any], config: AttackConfig, documents: Path) -> dict[str, Any] | None:
    """The three cells of ``agent`` (a ``list_agents`` entry) from its attack document, when there is one for the
    same weights with the same settings (``_IRRELEVANT`` aside) and it evaluated both methods; else None."""
    path = document_path(agent["id"], documents)
    try:
        document = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    wanted = {k: v for k, v in asdict(config).items() if k not in _IRRELEVANT}
    given = {k: v for k, v in (document.get("config") or {}).items() if k not in _IRRELEVANT}
    if (document.get("agent") != agent["id"] or document.get("agent_sha256") != agent.get("weights_sha256")
            or given != wanted):
        return None
    try:
        source = path.resolve()  # relative to the working directory when inside it: the cache is committed
        return {**_cells(document), "source": str(source.relative_to(Path.cwd()) if source.is_relative_to(Path.cwd())
                                                  else source)}
    except (KeyError, TypeError):
        return None


def collect(
    config: AttackConfig, *, root: Path = CHECKPOINT_ROOT, layouts: Sequence[str] = PAPER_LAYOUTS,
    progress: Callable[[str], None] | None = None, cache: Path | None = None,
    documents: Path | None = ATTACK_DOCUMENTS, workers: int = 1, threads: int = 1,
    agents: Collection[str] | None = None, measure_missing: bool = True,
) -> dict[str, dict[str, dict[str, Any]]]:
    """results[method][layout] = {attack: {mean, se}, "agents": [...]} over every shipped agent of that method.

    Several agents (seeds) of one method and layout are pooled as the paper does (it averages over agents): the
    mean of their means, with s.e. sqrt(sum se^2) / n. With ``cache`` (a JSON file) measured agents are stored and
    reused, keyed by agent id, weights digest and attack settings. With ``documents`` (a folder of attack documents),
    an agent attacked there with the same weights and settings is read from its document (``from_attack_document``).
    With ``workers`` > 1 the agents left to measure are measured that many at a time in separate processes of
    ``threads`` torch threads each (the cache is written by this process, after each agent). With ``agents`` (ids),
    only those agents are tabulated (and measured): how the queue measures each defended agent as soon as it exists.
    With ``measure_missing`` False nothing is measured: agents in neither the cache nor the documents are left out
    (``unmeasured`` names them), for a table of what is measured so far while the rest is still being computed.

    Several processes may share one cache: each write takes an exclusive lock on ``<cache>.lock``, reads the file
    again and adds its entry, so agents measured at the same time by different processes are all kept.
    """
    if workers < 1 or threads < 1:
        raise ValueError(f"workers and threads must be at least 1, got {workers} and {threads}")
    if agents is not None and not agents:
        raise ValueError("agents, when given, must name at least one agent")
    store = _read_cache(cache) if cache is not None else {}
    say = progress or (lambda _message: None)

    def keep(key: str, cells: dict[str, Any]) -> None:
        store[key] = cells
        if cache is not None:
            store.update(_add_to_cache(cache, key, cells))

    rows, todo = [], []
    listed = sorted(list_agents(root=root), key=lambda a: a["id"])
    unknown = sorted(set(agents or ()) - {a["id"] for a in listed})
    if unknown:
        raise ValueError(f"unknown agent(s) {', '.join(unknown)} (not under {root})")
    for agent, method in table_agents(listed, layouts, agents):
        layout = agent["layout"]
        key = f"{agent['id']}@{agent.get('weights_sha256')}@{json.dumps(asdict(config), sort_keys=True)}"
        rows.append((method, layout, agent["id"], key))
        if key not in store:
            found = from_attack_document(agent, config, documents) if documents is not None else None
            if found:
                say(f"reading {agent['id']} from {found['source']}")
                keep(key, found)
            elif measure_missing:
                todo.append((agent["id"], key))
            else:
                say(f"not measured yet: {agent['id']}")
                rows.pop()
    if workers == 1:
        for agent_id, key in todo:
            say(f"measuring {agent_id}")
            keep(key, measure(agent_id, config, root=root))
    elif todo:
        import multiprocessing

        say(f"measuring {len(todo)} agents, {workers} at a time: {', '.join(a for a, _ in todo)}")
        with multiprocessing.get_context("spawn").Pool(workers) as workers_pool:
            jobs = [(agent_id, key, config, str(root), threads) for agent_id, key in todo]
            for agent_id, key, cells in workers_pool.imap_unordered(_measure_job, jobs):
                say(f"measured {agent_id}")
                keep(key, cells)
    measured: dict[str, dict[str, list[tuple[str, dict[str, dict[str, float]]]]]] = {}
    for method, layout, agent_id, key in rows:
        measured.setdefault(method, {}).setdefault(layout, []).append((agent_id, store[key]))
    return pool(measured)


def _read_cache(cache: Path) -> dict[str, Any]:
    try:
        return json.loads(cache.read_text())
    except FileNotFoundError:
        return {}
    except ValueError as error:
        raise ValueError(f"the measurement cache {cache} is not valid JSON ({error}); fix or remove it") from None


def _add_to_cache(cache: Path, key: str, cells: dict[str, Any]) -> dict[str, Any]:
    """Add one entry to ``cache`` under an exclusive lock, merged with what other processes wrote meanwhile, written
    to a temporary file and renamed (a reader never sees half a file). Returns the whole cache."""
    cache.parent.mkdir(parents=True, exist_ok=True)
    with open(cache.with_name(cache.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        store = _read_cache(cache)
        store[key] = cells
        partial = cache.with_name(f".{cache.name}.{os.getpid()}.tmp")
        partial.write_text(json.dumps(store, indent=1))
        partial.replace(cache)
    return store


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


def unmeasured(results, *, root: Path = CHECKPOINT_ROOT, layouts: Sequence[str] = PAPER_LAYOUTS) -> list[str]:
    """The agents of ``layouts`` with a Table-I row that ``results`` leaves out (``collect(measure_missing=False)``)."""
    present = {a for per_layout in results.values() for entry in per_layout.values() for a in entry["agents"]}
    return sorted(a["id"] for a, _ in table_agents(list_agents(root=root), layouts) if a["id"] not in present)


def _measure_job(job: tuple[str, str, AttackConfig, str, int]) -> tuple[str, str, dict[str, dict[str, float]]]:
    import torch

    agent_id, key, config, root, threads = job
    torch.set_num_threads(threads)
    return agent_id, key, measure(agent_id, config, root=Path(root))


def table_method(algorithm: str | None) -> str | None:
    """The Table-I row of an agent's sidecar algorithm (``bat_sp`` -> ``BAT+SP``), None when it has none."""
    return {v: k for k, v in METHOD_ALGORITHMS.items()}.get(algorithm)


def pool(measured: dict[str, dict[str, list[tuple[str, dict[str, dict[str, float]]]]]]
         ) -> dict[str, dict[str, dict[str, Any]]]:
    """measured[method][layout] = [(agent id, measure(...)), ...] -> results[method][layout], agents pooled."""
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
            results.setdefault(method, {})[layout] = pooled
    return results


def _fmt(entry: dict[str, float] | None) -> str:
    return "-" if not entry else f"{entry['mean']:.1f} +- {entry['se']:.1f}"


def _vs(a: dict[str, float], b: dict[str, float]) -> str:
    return f"{a['mean']:.1f} +- {a['se']:.1f} vs {b['mean']:.1f} +- {b['se']:.1f}"


# The paper's Table I has no rows for the original agents; its verdict on "BAT's clean score is at least the
# original's" compares BAT with the agent it would otherwise ship, the same agent trained on (Extra SP / Extra FCP).
PAPER_ORIGINALS = {"SP (original)": "Extra SP", "FCP (original)": "Extra FCP"}

Cell = Callable[[str, str], dict[str, float] | None]  # (method, attack) -> {mean, se} of one layout, or None


def _checks(cell: Cell, baselines: Sequence[str]) -> list[tuple[str, str, bool]]:
    """(claim, its numbers, holds) of the paper's claims on one layout, for the BAT rows and ``baselines`` that
    ``cell`` has. As in the attack report, "a beats b" holds when a is above b by more than two combined standard
    errors (``clearly_below``); "at least" and "strongest" fail only when clearly below."""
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
        detail = "; ".join(f"{b} {_fmt(cell(b, 'Our attack'))}" for b in present)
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
    for layout, method, why in _no_states(results, layouts, "Our attack"):
        lines.append(f"- {layout}: {method} has no Our-attack cell, so these claims leave it out "
                     f"(and so do the paper's verdicts beside them): {'; '.join(why)}")
    return lines


def _no_states(results, layouts: Sequence[str], attack: str) -> list[tuple[str, str, list[str]]]:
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


def markdown(results, *, layouts: Sequence[str] = PAPER_LAYOUTS, command: str = "",
             missing: Sequence[str] = ()) -> str:
    lines = ["# Defense results (the paper's Table I)", ""]
    if command:
        lines += [f"Regenerate: `{command}`", ""]
    if missing:
        lines += [(f"**Partial table**: {len(missing)} shipped agent(s) not measured yet, left out of every cell and "
                   f"claim below: {', '.join(missing)}."), ""]
    lines += [("Team score, 100 games x 800 steps from each start state, mean +- s.e. over all games of all states. "
               "Random: 40 random 3-unit states; Our attack: the 10 strongest first-order states computed against "
               "that agent itself. Each cell: ours / the paper's. The original rows (SP, FCP) hold the agents that "
               "were defended (the defended agents' parents)."), "",
              "| method | attack | " + " | ".join(layouts) + " |", "|---|---|" + "---|" * len(layouts)]
    for method in METHOD_ALGORITHMS:
        for attack in ATTACKS:
            cells = []
            for layout in layouts:
                entry = results.get(method, {}).get(layout, {})
                paper = paper_cell(method, attack, layout)
                theirs = f"{paper[0]:.1f} +- {paper[1]:.1f}" if paper else "-"
                ours = "no state" if attack in entry.get("no_state", {}) else _fmt(entry.get(attack))
                cells.append(f"{ours} / {theirs}")
            lines.append(f"| {method} | {attack} | " + " | ".join(cells) + " |")
    empty = [f"{method} on {layout}, {attack} ({'; '.join(why)})"
             for attack in ATTACKS for layout, method, why in _no_states(results, layouts, attack)]
    if empty:
        lines += ["", "No state: the attack found no state to evaluate, so the cell is empty: " + "; ".join(empty)]
    agents = sorted(a for per_layout in results.values() for e in per_layout.values() for a in e["agents"])
    lines += ["", "Agents measured: " + (", ".join(agents) or "none"), "",
        "## Claims", ""] + claims(results, layouts)
    lines += ["", "## Where our reproduction disagrees with the paper", "",
              ("Each claim decided again on the paper's own Table I, over the same baselines as ours (its verdict on "
               "the clean score compares BAT with its Extra SP / Extra FCP row: it has no row for the original "
               "agents). Its grids for every layout but coordination_ring differ from ours (ours are "
               "reconstructions), so on those layouts compare the verdicts, not the scores."), ""]
    lines += disagreements(results, layouts)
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
