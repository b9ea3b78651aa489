"""The BAT ablation's table (core.defense.ablation): which runs each row reads, the CPU seconds its recipe's job
takes, and each score's share of full BAT's, from a hand-made work folder."""

from __future__ import annotations

import json

import pytest

from core.defense.ablation import recipe_tag, rows, run_stage, stop_epoch
from core.errors import Refused


def _history(losses: list[float]) -> list[dict]:
    return [{"epoch": e, "val_loss": v, "seconds": 0.0 if e == 0 else 1.0} for e, v in enumerate(losses)]


def test_the_patience_stop_and_the_tags() -> None:
    history = _history([9.0, 1.0, 0.5, 0.6, 0.7, 0.8, 0.4])
    assert stop_epoch(history, 3, 0.0) == 5 and stop_epoch(history, None, 0.0) == 6
    assert recipe_tag(None, 0.0) == "ks100" and recipe_tag(5, 0.01) == "ks-p5-d0.01"


def test_rows_read_the_measured_candidates_with_their_job_cpu_seconds(tmp_path) -> None:
    folder = tmp_path / "ring"
    (folder / "ks100").mkdir(parents=True)
    history = _history([9.0, 1.0, 0.5, 0.6, 0.7, 0.8, 0.4])  # patience 3 stops after epoch 5, best kept 2
    (folder / "ks100" / "kickstart_progress.json").write_text(json.dumps({"history": history}))
    (folder / "times.json").write_text(json.dumps({
        "perturbed_set": {"cpu_s": 2.0}, "dataset": {"cpu_s": 1.0}, "kickstart_100": {"cpu_s": 70.0},
        "finetune": {"ks-p3-d0-ft250000": {"cpu_s": 100.0}}}))
    score = {"mean": 300.0, "se": 1.0}
    (tmp_path / "measurements.json").write_text(json.dumps({
        "shipped/ring/bat_sp-s0|first-order": {"clean": {"mean": 400.0, "se": 1.0}, "first-order": score},
        "ks-p3-d0-ft250000/ring|first-order": {"clean": {"mean": 380.0, "se": 1.0},
                                               "first-order": {"mean": 150.0, "se": 2.0}}}))
    table = rows("ring", tmp_path, 3, 0.0)
    assert [r["candidate"] for r in table] == ["shipped/ring/bat_sp-s0", "ks-p3-d0-ft250000/ring"]
    fast = table[1]
    # set + dataset + the kick-start's share of its 100-epoch CPU time (1 + 5 epochs of 1 + 6 s) + the fine-tune
    assert fast["cpu_s"] == pytest.approx(2.0 + 1.0 + 70.0 * 6 / 7 + 100.0, abs=0.1)
    assert fast["kickstart_epochs"] == "5 (kept 2)" and fast["first-order"]["mean"] == 150.0


def test_an_unknown_stage_is_refused(tmp_path) -> None:
    with pytest.raises(Refused, match="unknown stage 'warm-up'"):
        run_stage("warm-up", "ring", tmp_path)
