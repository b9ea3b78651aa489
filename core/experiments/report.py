"""The grid's report under ``docs/results/<spec>/``: the attack figure (Figure 4) and Table I as markdown and plotly
HTML, built only from the stored task results and the attack documents they point to, and a summary of the tasks
(``README.md``, unless the spec says ``summary = false``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from core.attack.document import AttackResult
from core.attack.results import attack_figure, markdown_report
from core.defense import table
from core.defense.strongest import STRONGEST
from core.experiments import committed
from core.experiments.spec import ExperimentSpec
from core.sim.bench import machine_info


def table_cells(spec: ExperimentSpec, entry: dict[str, Any]) -> dict[str, Any]:
    """A measure task's Table-I cells, with its "Strongest attack" cell (None: pending) when the spec asks for it."""
    cells = entry["result"]["cells"]
    if spec.measure.strongest is None:
        return cells
    result = entry["result"]
    cell = committed.strongest_cell(result["agent"], result.get("weights_sha256"), entry["params"]["config"],
                                    committed.REPO / spec.measure.strongest)
    return {**cells, STRONGEST: None if cell is None else {"mean": cell["mean"], "se": cell["se"]}}


def write_report(spec: ExperimentSpec, results: dict[str, dict[str, Any]], out_dir: Path, *, command: str,
                 wall_clock_s: float, backend: str) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    documents = [AttackResult.read(Path(e["result"]["document"])) for t, e in sorted(results.items())
                 if t.startswith("attack:") and e["status"] == "done"]
    if documents:
        path = out_dir / "attack.md"
        path.write_text(markdown_report(documents, command=command))
        written.append(path)
        figure = attack_figure(documents)
        figure.write_html(out_dir / "attack.html", include_plotlyjs="directory")  # one plotly.min.js beside
        written.append(out_dir / "attack.html")
    measured: dict[str, dict[str, list]] = {}
    for task_id, entry in sorted(results.items()):
        if task_id.startswith("measure:") and entry["status"] == "done":
            agent = entry["result"]["agent"]
            layout, name = agent.split("/")
            method = table.table_method(name.rsplit("-s", 1)[0])
            if method is not None:
                measured.setdefault(method, {}).setdefault(layout, []).append((agent, table_cells(spec, entry)))
    if measured:
        pooled = table.pool(measured)
        path = out_dir / "defense.md"
        path.write_text(table.markdown(pooled, layouts=spec.layouts, command=command))
        table.figure(pooled, layouts=spec.layouts).write_html(out_dir / "defense.html", include_plotlyjs="directory")
        written += [path, out_dir / "defense.html"]
    if not spec.summary:
        return written
    failed = {t: e for t, e in results.items() if e["status"] in ("failed", "blocked")}
    machine = machine_info()
    lines = [f"# Experiment grid `{spec.name}`", "", f"Regenerate: `{command}`", "",
             (f"Machine: {machine.get('cpu')}, {machine.get('cores')} cores, torch {machine.get('torch')}; "
              f"backend {backend}; date {machine.get('date')}; wall-clock of this run {wall_clock_s:.0f} s "
              "(tasks whose results were already stored were not rerun)."), "",
             (f"Tasks: {len(results)}; done {sum(e['status'] == 'done' for e in results.values())} "
              f"({sum(bool(e.get('skipped')) for e in results.values())} from earlier runs or reused agents), failed "
              f"{sum(e['status'] == 'failed' for e in results.values())}, blocked "
              f"{sum(e['status'] == 'blocked' for e in results.values())}."), "",
             "| task | status | seconds | note |", "|---|---|---|---|"]
    for task_id, entry in results.items():
        result = entry.get("result") or {}
        note = entry.get("error") or ""
        if result.get("reused"):
            steps = result.get("steps")
            note = f"reused ({steps:,} steps)" if isinstance(steps, int) else "reused (its sidecar records no steps)"
        lines.append(f"| {task_id} | {entry['status']} | {result.get('seconds', '-')} | {note} |")
    if failed:
        lines += ["", "Failed or blocked tasks are retried by running the same command again."]
    path = out_dir / "README.md"
    path.write_text("\n".join(lines) + "\n")
    written.append(path)
    return written
