#!/usr/bin/env python3
"""Print how RADIAL-PPO runs trained, window by window, from their job folders' training logs.

Usage: python scripts/radial_course.py [job folders] [--window 200000] [--out docs/results/radial-course.md]
(virtual environment active; the folders default to every runs/defense/*radial*/ that holds a training log)

For each run and each window of env steps: epsilon at the window's end (the bound's radius, ``charts/radial_eps``),
the median and best training score per 400 steps (an update's mean over the episodes it ended), and the medians of
the policy entropy (uniform over 6 actions: 1.79), of the mean logit interval width under the bound
(``losses/radial_logit_width``) and of the shaping factor. These are the figures behind README's account of the
RADIAL runs ("Defenses"). The trainer logs each update once (a resumed run first drops the records past its
saved state), so an update logged twice or out of order is refused as a damaged log.
With ``--out``, the tables go to that file as well and a plotly figure of the per-update scores and epsilon beside
it (same name, .html).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LOG = Path("finetune") / "metrics.jsonl"


def read_updates(log: Path) -> list[dict]:
    """The log's records, one per update, in update order (``ValueError`` naming the line otherwise)."""
    records: list[dict] = []
    for line_no, line in enumerate(log.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            raise ValueError(f"{log}:{line_no}: not a JSON record ({error})") from None
        if records and int(record["update"]) <= int(records[-1]["update"]):
            raise ValueError(f"{log}:{line_no}: update {record['update']} after update {records[-1]['update']}")
        records.append(record)
    return records


def _finite(values: list) -> list[float]:
    return [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]


def _median(values: list) -> float:
    finite = _finite(values)
    return statistics.median(finite) if finite else math.nan


def _best(values: list) -> float:
    return max(_finite(values), default=math.nan)


def windows(records: list[dict], window: int) -> list[dict]:
    """One summary per ``window`` env steps (the last one may be shorter)."""
    groups: dict[int, list[dict]] = {}
    for record in records:
        groups.setdefault((int(record["global_step"]) - 1) // window, []).append(record)
    rows = []
    for index in sorted(groups):
        group = groups[index]
        rows.append({
            "from": index * window, "to": int(group[-1]["global_step"]),
            "eps": group[-1].get("charts/radial_eps", 0.0),
            "score_median": _median([r.get("charts/episode_score") for r in group]),
            "score_best": _best([r.get("charts/episode_score") for r in group]),
            "entropy": _median([r.get("losses/entropy") for r in group]),
            "width": _median([r.get("losses/radial_logit_width", 0.0) for r in group]),
            "shaping": _median([r.get("charts/shaping_factor") for r in group]),
        })
    return rows


def _steps(n: int) -> str:
    return f"{n / 1e6:.1f}M"


def markdown(name: str, records: list[dict], window: int) -> str:
    total = int(records[-1].get("total_steps", records[-1]["global_step"]))
    scored = sum(1 for r in records if (r.get("charts/episode_score") or 0) > 0)
    summary = (f"{len(records)} updates logged, {_steps(int(records[-1]['global_step']))} of {_steps(total)} "
               f"steps; training score above 0 in {scored} of them.")
    lines = [f"## {name}", "", summary, "",
             "| steps | epsilon at end | score, median | score, best | entropy | logit width | shaping |",
             "|---|---|---|---|---|---|---|"]
    for row in windows(records, window):
        lines.append(f"| {_steps(row['from'])}-{_steps(row['to'])} | {row['eps']:.1e} | {row['score_median']:.1f} | "
                     f"{row['score_best']:.1f} | {row['entropy']:.2f} | {row['width']:.3g} | {row['shaping']:.2f} |")
    return "\n".join(lines) + "\n"


def figure(runs: dict[str, list[dict]]):
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08,
                        subplot_titles=("training score per 400 steps (an update's mean)", "epsilon"))
    for name, records in runs.items():
        steps = [r["global_step"] for r in records]
        fig.add_trace(go.Scatter(x=steps, y=[r.get("charts/episode_score") for r in records], name=name,
                                 mode="lines", legendgroup=name), row=1, col=1)
        fig.add_trace(go.Scatter(x=steps, y=[r.get("charts/radial_eps") or None for r in records], name=name,
                                 mode="lines", legendgroup=name, showlegend=False), row=2, col=1)
    fig.update_yaxes(type="log", row=2, col=1)
    fig.update_xaxes(title_text="env steps", row=2, col=1)
    fig.update_layout(title="RADIAL-PPO runs from scratch in self-play", height=700)
    return fig


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*", type=Path, help="job folders (default: runs/defense/*radial*/)")
    parser.add_argument("--window", type=int, default=200_000, help="env steps per table row (default 200000)")
    parser.add_argument("--out", type=Path, help="also write the tables here, and the figure beside it (.html)")
    args = parser.parse_args(argv)
    if args.window < 1:
        parser.error(f"--window must be at least 1, got {args.window}")
    folders = args.folders or sorted(p for p in (ROOT / "runs" / "defense").glob("*radial*") if (p / LOG).is_file())
    if not folders:
        parser.error("no RADIAL job folder with a training log under runs/defense/; name the folders")
    runs: dict[str, list[dict]] = {}
    for folder in folders:
        if not (folder / LOG).is_file():
            parser.error(f"{folder} has no training log ({LOG})")
        try:
            records = read_updates(folder / LOG)
        except ValueError as error:
            parser.error(str(error))
        if not records:
            parser.error(f"{folder / LOG} is empty")
        resolved = folder.resolve()
        inside = resolved.is_relative_to(ROOT / "runs" / "defense")
        runs[str(resolved.relative_to(ROOT / "runs" / "defense")) if inside else folder.name] = records
    text = "\n".join(markdown(name, records, args.window) for name, records in runs.items())
    sys.stdout.write(text)
    if args.out is not None:
        header = ("# RADIAL-PPO: how the runs trained\n\n"
                  f"Regenerate: `python scripts/radial_course.py {' '.join(str(f) for f in args.folders)}"
                  f"{' ' if args.folders else ''}--window {args.window} --out {args.out}` (the job folders are "
                  "under runs/, not committed).\n\n")
        args.out.write_text(header + text)
        figure(runs).write_html(args.out.with_suffix(".html"), include_plotlyjs="directory")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
