"""Foreign agents: safetensors of our network family, black-box Python policies, pickles refused, the registry."""

from __future__ import annotations

import io
import json
import pickle
import sys
import zipfile
from pathlib import Path

import pytest
import torch
from safetensors.torch import save as save_safetensors

from core.agents.imports.importer import import_agent, import_python_agent
from core.agents.network import ActorCritic, NetworkConfig
from core.agents.registry import imported_agents, load_agent, read_sidecar
from core.attack.config import AttackConfig
from core.attack.engine import attack_model
from core.errors import Refused
from core.eval import evaluate
from core.paths import user_agents_root
from core.sim.layouts import load_layout

DATA = Path(__file__).parent / "data"
TINY_ATTACK = AttackConfig(trajectories=2, trajectory_steps=20, eval_games=2, eval_steps=20, k=2, k_random=2,
                           search_games=2, search_beam=1, ground_truth_games=2)


def _weights(config: NetworkConfig, seed: int = 0) -> bytes:
    torch.manual_seed(seed)
    model = ActorCritic(config)
    return save_safetensors({k: v.contiguous() for k, v in model.state_dict().items()})


def _stored() -> list[Path]:
    root = user_agents_root()
    return sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []


def test_safetensors_of_another_width_and_depth_import_and_play():
    layout = load_layout("cramped_room")
    config = NetworkConfig(height=layout.height, width=layout.width, conv_filters=8, hidden_size=32, hidden_layers=2)
    data = _weights(config)
    row = import_agent(data, layout="cramped_room", name="narrow", filename="narrow.safetensors")
    assert row["id"] == "cramped_room/narrow"
    assert row["network"]["conv_filters"] == 8 and row["network"]["hidden_layers"] == 2
    assert row["source"]["format"] == "safetensors" and row["made_by"] == "cli" and row["layout"] == "cramped_room"
    model, meta = load_agent("cramped_room/narrow")
    assert meta["source"]["sha256"] == row["source"]["sha256"]
    assert [a["id"] for a in imported_agents()] == ["cramped_room/narrow"]
    result = evaluate(model, layout, games=2, steps=20, seed=0)
    assert result.games == 2


@pytest.mark.parametrize("case, message", [
    ("wrong-size", "another grid size"),
    ("nan", "not finite"),
    ("truncated", "not a safetensors file"),
    ("pickle", "pickle"),
    ("torch-save", "zip archive"),
    ("empty", "empty"),
    ("not-ours", "not batlab's actor-critic family"),
    ("bad-name", "agent name must be"),
    ("shipped-name", "exists already"),
    ("unknown-layout", "unknown layout"),
])
def test_bad_safetensors_are_refused_and_nothing_is_stored(case, message):
    layout = load_layout("cramped_room")
    good = NetworkConfig(height=layout.height, width=layout.width)
    name, data, kitchen = "bad", _weights(good), "cramped_room"
    if case == "wrong-size":
        data = _weights(NetworkConfig(height=5, width=7))
    elif case == "nan":
        torch.manual_seed(0)
        model = ActorCritic(good)
        with torch.no_grad():
            model.logits_head.bias.fill_(float("nan"))
        data = save_safetensors({k: v.contiguous() for k, v in model.state_dict().items()})
    elif case == "truncated":
        data = data[: len(data) // 2]
    elif case == "pickle":
        data = pickle.dumps({"weights": [1, 2, 3]})
    elif case == "torch-save":
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr("archive/data.pkl", pickle.dumps({"a": 1}))
        data = buffer.getvalue()
    elif case == "empty":
        data = b""
    elif case == "not-ours":
        data = save_safetensors({"weight": torch.zeros(3, 3)})
    elif case == "bad-name":
        name = "Bad Name!"
    elif case == "shipped-name":
        kitchen, name = "cross", "sp-s0"
        data = _weights(NetworkConfig(height=7, width=7))
    elif case == "unknown-layout":
        kitchen = "no_such_kitchen"
    with pytest.raises(Refused, match=message):
        import_agent(data, layout=kitchen, name=name, filename="agent.safetensors")
    assert _stored() == []


def test_pickle_suffixes_are_refused_before_reading(tmp_path):
    path = tmp_path / "policy.pt"
    path.write_bytes(b"anything")
    with pytest.raises(Refused, match="never unpickles"):
        import_agent(path, layout="cramped_room", name="pt")
    assert _stored() == []


def test_format_must_be_known():
    with pytest.raises(Refused, match="say the format"):
        import_agent(b"1234", layout="cramped_room", name="what", filename="agent.h5")


@pytest.fixture
def byo_path(monkeypatch):
    monkeypatch.syspath_prepend(str(DATA))
    yield
    sys.modules.pop("byo_agents", None)


def test_python_policy_needs_allow_code(byo_path):
    with pytest.raises(Refused, match="--allow-code"):
        import_python_agent("byo_agents:make_scripted_agent", layout="cramped_room", name="scripted")
    assert _stored() == []
    with pytest.raises(Refused, match="neither a batlab Policy .* nor an overcooked_ai Agent"):
        import_python_agent("byo_agents:make_broken_agent", layout="cramped_room", name="broken", allow_code=True)
    with pytest.raises(Refused, match="module:callable"):
        import_python_agent("not an entry", layout="cramped_room", name="broken", allow_code=True)
    assert _stored() == []


def test_overcooked_agent_is_a_black_box_evaluated_and_searched_but_not_differentiated(byo_path):
    """The scripted planner behind overcooked_ai's Agent interface: it plays as the planner itself does, the
    gradient-free attack methods run on it and J is refused with the reason."""
    from core.agents.scripted import ScriptedPair

    row = import_python_agent("byo_agents:make_scripted_agent", layout="cramped_room", name="scripted",
                              allow_code=True)
    assert row["format"] == "python" and read_sidecar("cramped_room/scripted")["entry"] == row["entry"]
    with pytest.raises(Refused, match="--allow-code"):
        load_agent("cramped_room/scripted")
    policy, meta = load_agent("cramped_room/scripted", allow_code=True)
    layout = load_layout("cramped_room")
    adapted = evaluate(policy, layout, games=2, steps=60, seed=0)
    direct = evaluate(ScriptedPair(layout), layout, games=2, steps=60, seed=0)
    assert adapted.scores == direct.scores and adapted.mean > 0
    result = attack_model(policy, layout, TINY_ATTACK, agent_id="cramped_room/scripted", meta=meta,
                          methods=("random", "random-f", "search"), with_ground_truth=True)
    assert set(result.methods) == {"random", "random-f", "search"}
    assert all(u.j is None for u in result.units) and all(u.true_drop is not None for u in result.units)
    assert result.ground_truth.spearman_all is None
    json.dumps(result.to_json(), allow_nan=False)  # a strict JSON document: no NaN J
    for method in ("first-order", "exact"):
        with pytest.raises(Refused, match="black-box policy with no logits"):
            attack_model(policy, layout, TINY_ATTACK, agent_id="cramped_room/scripted", meta=meta, methods=(method,))
