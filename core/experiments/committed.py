"""Results committed to the repository that settle a task without running it: the attack documents
(``docs/results/attacks/<layout>__<name>/attack.json``) and the Table-I measurements
(``docs/results/defense-measurements.json``, an export of measure tasks' results).

A document or a measurement counts only for the same agent weights (its digest) and the same settings, so a
changed checkpoint or setting is computed again. Documents are read as JSON dicts through ``read_document``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from core.attack.results import document_path
from core.defense.table import document_cells
from core.errors import Refused

REPO = Path(__file__).resolve().parents[2]
MEASUREMENTS = REPO / "docs" / "results" / "defense-measurements.json"
# Settings that change nothing in No attack, Random and Our attack (only the ground truth and the search attack).
IRRELEVANT_TO_CELLS = ("ground_truth_games", "search_games", "search_beam")


def read_document(path: Path) -> dict[str, Any] | None:
    """An attack document as a dict, None when there is none or it is not JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _shown(path: Path) -> str:
    """A path relative to the repository when inside it (the measurements file is committed)."""
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def attack_summary(document: dict[str, Any], path: Path) -> dict[str, Any]:
    """An attack task's result: where its document is and the scores the grid report shows."""
    evaluations = {m: document["methods"][m].get("evaluation") for m in document["methods"]}
    keep = ("mean", "se")
    return {"agent": document["agent"], "document": str(path),
            "no_attack": {k: document["no_attack"][k] for k in keep},
            "methods": {m: ({k: e[k] for k in keep} if e else None) for m, e in evaluations.items()},
            "spearman": {k: (document.get("ground_truth") or {}).get(f"spearman_{k}") for k in ("all", "kept")}}


def attack_from_document(params: dict[str, Any], weights_sha256: str | None, documents: Path) -> dict[str, Any] | None:
    """An attack task's result from the agent's document when it was computed for the same weights with the same
    settings and holds every method (and the ground truth) the task asks for; else None."""
    path = document_path(params["agent"], documents)
    document = read_document(path)
    if (document is None or document.get("agent") != params["agent"] or weights_sha256 is None
            or document.get("agent_sha256") != weights_sha256 or document.get("config") != params["config"]
            or not set(params["methods"]) <= set(document.get("methods") or {})
            or (params["ground_truth"] and not document.get("ground_truth"))):
        return None
    return {**attack_summary(document, path), "reused": True, "seconds": 0.0}


def cells_from_document(agent_id: str, weights_sha256: str | None, config: dict[str, Any],
                        documents: Path) -> dict[str, Any] | None:
    """The three Table-I cells of an agent from its attack document, when there is one for the same weights with the
    same settings (``IRRELEVANT_TO_CELLS`` aside) and it evaluated both methods; else None."""
    path = document_path(agent_id, documents)
    document = read_document(path)
    if document is None:
        return None
    wanted = {k: v for k, v in config.items() if k not in IRRELEVANT_TO_CELLS}
    given = {k: v for k, v in (document.get("config") or {}).items() if k not in IRRELEVANT_TO_CELLS}
    if document.get("agent") != agent_id or document.get("agent_sha256") != weights_sha256 or given != wanted:
        return None
    try:
        return {**document_cells(document), "source": _shown(path)}
    except (KeyError, TypeError):
        return None


def measurement_key(agent_id: str, weights_sha256: str | None, config: dict[str, Any]) -> str:
    """The key of one agent's cells in the measurements file: agent, weights digest and attack settings."""
    return f"{agent_id}@{weights_sha256}@{json.dumps(config, sort_keys=True)}"


def read_measurements(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        return {}
    except ValueError as error:
        raise Refused(f"the measurements file {path} is not valid JSON ({error}); fix or remove it") from None


def export_measurements(path: Path, measured: dict[str, dict[str, Any]]) -> list[str]:
    """Add ``measured`` ({key: cells}) to the measurements file, keeping its entries and their order; written (to a
    temporary file, then renamed) only when something is new or changed. Returns the keys written."""
    store = read_measurements(path)
    changed = [key for key, cells in measured.items() if store.get(key) != cells]
    if changed:
        store.update({key: measured[key] for key in changed})
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".{path.name}.tmp")
        partial.write_text(json.dumps(store, indent=1))
        partial.replace(path)
    return changed
