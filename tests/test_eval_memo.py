"""Evaluation's remembered logits (core.eval.RememberedLogits): the same logits bit for bit, so the same games, as the
network's forward over the whole batch, on the machine the tests run on; and only where that holds."""

from __future__ import annotations

import pytest
import torch

import core.eval as evaluation
from core.agents.network import ActorCritic, NetworkConfig
from core.agents.registry import load_agent
from core.eval import MEMO_MIN_ROWS, RememberedLogits, evaluate
from core.sim.layouts import load_layout


def _logged(monkeypatch, remember: bool, *args, **kwargs):
    """An evaluation with the memo on or off, and the logits of every step."""
    if not remember:
        monkeypatch.setattr(evaluation, "_remembered", lambda policy: policy)
    logits = []
    result = evaluate(*args, observer=lambda first, t, state, obs, step_logits: logits.append(step_logits.clone()),
                      **kwargs)
    monkeypatch.undo()
    return result, logits


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread (the fast path on 2 cores); the 2-thread case sets its own."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("threads", [1, pytest.param(2, marks=pytest.mark.slow)])
@pytest.mark.parametrize("agent", ["coordination_ring/sp-s0", "matrix/sp-s0"])
def test_remembered_logits_are_the_full_batchs_bit_for_bit(monkeypatch, agent: str, threads: int) -> None:
    torch.set_num_threads(threads)
    model, meta = load_agent(agent)
    layout = load_layout(meta["layout"])
    steps = 150 if threads == 1 else 50  # two threads share CI's two cores with the other test worker: shorter
    plain, plain_logits = _logged(monkeypatch, False, model, layout, games=30, steps=steps, seed=3)
    remembered, remembered_logits = _logged(monkeypatch, True, model, layout, games=30, steps=steps, seed=3)
    assert remembered.scores == plain.scores
    assert all(torch.equal(a, b) for a, b in zip(plain_logits, remembered_logits, strict=True))


def test_cross_play_with_remembered_logits_plays_the_same_games(monkeypatch) -> None:
    s0, meta = load_agent("coordination_ring/sp-s0")
    s1, _ = load_agent("coordination_ring/sp-s1")
    layout = load_layout(meta["layout"])
    monkeypatch.setattr(evaluation, "_remembered", lambda policy: policy)
    plain = evaluate(s0, layout, games=30, steps=150, seed=1, partner=s1)
    monkeypatch.undo()
    assert evaluate(s0, layout, games=30, steps=150, seed=1, partner=s1).scores == plain.scores


def test_the_memo_computes_each_observation_once_and_small_batches_not_at_all() -> None:
    torch.manual_seed(0)
    network = ActorCritic(NetworkConfig(height=5, width=5))
    calls = []
    original = network.logits
    network.logits = lambda obs: calls.append(obs.shape[0]) or original(obs)  # type: ignore[method-assign]
    memo = RememberedLogits(network)
    distinct = torch.randint(0, 2, (3, 26, 5, 5), dtype=torch.uint8)
    batch = distinct[torch.arange(80) % 3]
    with torch.inference_mode():
        first = memo.logits(batch)
        again = memo.logits(batch.flip(0))
        small = memo.logits(batch[:MEMO_MIN_ROWS])
        assert torch.equal(first, original(batch))
    assert calls == [MEMO_MIN_ROWS, MEMO_MIN_ROWS]  # the 3 new ones padded to the minimum; then the small batch, passed through
    assert torch.equal(again, first.flip(0)) and torch.equal(small, first[:MEMO_MIN_ROWS])
