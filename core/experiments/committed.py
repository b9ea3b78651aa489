"""Results committed to the repository that settle a task without running it: the attack documents
(``docs/results/attacks/<layout>__<name>/attack.json``) and the Table-I measurements
(``docs/results/defense-measurements.json``, an export of measure tasks' results).

A document or a measurement counts only for the same agent weights (its digest) and the same settings, so a
changed checkpoint or setting is computed again. Documents are read as typed ``AttackResult``s (``read_document``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from core.attack.config import AttackConfig
from core.attack.document import AttackResult
from core.attack.results import document_path
from core.defense.table import document_cells
from core.errors import Refused

REPO = Path(__file__).resolve().parents[2]
MEASUREMENTS = REPO / "docs" / "results" / "defense-measurements.json"
# Settings that change nothing in No attack, Random and Our attack (only the ground truth and the search attack).
IRRELEVANT_TO_CELLS = ("ground_truth_games", "search_games", "search_beam")


def settings_key(config: dict[str, Any]) -> dict[str, Any]:
    """Attack settings as the grid keys them (``AttackConfig.to_key``), whether given in full or keyed already."""
    return AttackConfig.from_json(config).to_key()


def read_document(path: Path) -> AttackResult | None:
    """The attack document at ``path``, None when there is none or it is not a readable one (it is then computed)."""
    try:
        return AttackResult.read(path)
    except Refused:
        return None


def _shown(path: Path) -> str:
    """A path relative to the repository when inside it (the measurements file is committed)."""
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def attack_summary(result: AttackResult, path: Path) -> dict[str, Any]:
    """An attack task's result: where its document is and the scores the grid report shows."""
    def score(evaluation) -> dict[str, float] | None:
        return None if evaluation is None else {"mean": evaluation.mean, "se": evaluation.se}

    truth = result.ground_truth
    return {"agent": result.agent, "document": str(path), "no_attack": score(result.no_attack),
            "methods": {name: score(entry.evaluation) for name, entry in result.methods.items()},
            "spearman": {"all": None if truth is None else truth.spearman_all,
                         "kept": None if truth is None else truth.spearman_kept}}


def attack_from_document(params: dict[str, Any], weights_sha256: str | None, documents: Path) -> dict[str, Any] | None:
    """An attack task's result from the agent's document when it was computed for the same weights with the same
    settings and holds every method (and the ground truth) the task asks for; else None."""
    path = document_path(params["agent"], documents)
    result = read_document(path)
    if (result is None or result.agent != params["agent"] or weights_sha256 is None
            or result.agent_sha256 != weights_sha256 or result.config.to_key() != settings_key(params["config"])
            or not set(params["methods"]) <= set(result.methods)
            or (params["ground_truth"] and result.ground_truth is None)):
        return None
    return {**attack_summary(result, path), "reused": True, "seconds": 0.0}


def cells_from_document(agent_id: str, weights_sha256: str | None, config: dict[str, Any],
                        documents: Path) -> dict[str, Any] | None:
    """The three Table-I cells of an agent from its attack document, when there is one for the same weights with the
    same settings (``IRRELEVANT_TO_CELLS`` aside) and it evaluated both methods; else None."""
    path = document_path(agent_id, documents)
    result = read_document(path)
    if result is None:
        return None
    wanted = {k: v for k, v in settings_key(config).items() if k not in IRRELEVANT_TO_CELLS}
    given = {k: v for k, v in result.config.to_key().items() if k not in IRRELEVANT_TO_CELLS}
    if result.agent != agent_id or result.agent_sha256 != weights_sha256 or given != wanted:
        return None
    try:
        return {**document_cells(result), "source": _shown(path)}
    except Refused:  # the document lacks one of the two methods: measured instead
        return None


def strongest_cell(agent_id: str, weights_sha256: str | None, config: dict[str, Any],
                   folder: Path) -> dict[str, Any] | None:
    """An agent's Table-I "Strongest attack" cell from its strongest-attack document under ``folder``, when there is
    one for the same weights and settings (``IRRELEVANT_TO_CELLS`` aside) with the method evaluated; else None."""
    path = document_path(agent_id, folder)
    result = read_document(path)
    if result is None or result.agent != agent_id or weights_sha256 is None or result.agent_sha256 != weights_sha256:
        return None
    wanted = {k: v for k, v in settings_key(config).items() if k not in IRRELEVANT_TO_CELLS}
    given = {k: v for k, v in result.config.to_key().items() if k not in IRRELEVANT_TO_CELLS}
    evaluation = result.evaluation("strongest")
    if given != wanted or evaluation is None:
        return None
    return {"mean": evaluation.mean, "se": evaluation.se, "source": _shown(path)}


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
