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

from core.agents.imports.importer import ImportOptions, import_agent, import_python_agent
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


def test_a_python_logits_policy_that_is_no_torch_module_is_checked_through_its_logits(byo_path):
    row = import_python_agent("byo_agents:make_uniform_policy", layout="cramped_room", name="uniform",
                              allow_code=True)
    assert row["format"] == "python"
    policy, _ = load_agent("cramped_room/uniform", allow_code=True)
    assert evaluate(policy, load_layout("cramped_room"), games=2, steps=20).games == 2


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


# ---------------------------------------------------------------------------------------------------- ONNX


class ChannelsLastPolicy(torch.nn.Module):
    """Another architecture: reads (N, H, W, 26) like overcooked_ai and JaxMARL, outputs probabilities, no value."""

    def __init__(self, height: int, width: int) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(26, 6, 3, padding=1)
        self.head = torch.nn.Linear(6 * height * width, 6)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = torch.tanh(self.conv(obs.permute(0, 3, 1, 2)))
        return torch.softmax(self.head(x.flatten(1)), dim=-1)


def _channels_last_onnx(tmp_path: Path, layout, *, seed: int = 0) -> Path:
    from core.agents.imports.onnx_export import export_module

    torch.manual_seed(seed)
    module = ChannelsLastPolicy(layout.height, layout.width)
    path = tmp_path / "policy.onnx"
    export_module(module, torch.zeros(2, layout.height, layout.width, 26), path, output_names=("probs",))
    return path


def _recorded_obs(layout, count: int = 1000) -> torch.Tensor:
    """``count`` observations of states our random policy visits (both chefs' views)."""
    from core.agents.policy import RandomPolicy
    from core.agents.rollout import rollout
    from core.sim.encoding import encode
    from core.sim.state import initial_state

    seen = []

    def hook(_t, before, _obs, _actions, _sparse, _shaped):
        seen.append(encode(layout, before, horizon=400))

    rollout(layout, RandomPolicy(0), initial_state(layout, 10), steps=count // 20, horizon=400, hook=hook)
    return torch.cat(seen).reshape(-1, 26, layout.height, layout.width)[:count]


def test_our_agent_through_onnx_and_back_is_the_same_agent(tmp_path):
    """Export a shipped agent to ONNX and import it: the same action distribution on 1,000 recorded states, the same
    J for every unit and the same evaluation score with the same seed."""
    from core.agents.imports.export import export_agent
    from core.attack.scoring import score_units

    original, _ = load_agent("coordination_ring/sp-s0")
    layout = load_layout("coordination_ring")
    path = export_agent("coordination_ring/sp-s0", tmp_path / "sp.onnx")
    row = import_agent(path, layout="coordination_ring", name="sp-roundtrip")
    assert row["format"] == "onnx" and row["network"]["value_output"] == 1
    imported, _ = load_agent("coordination_ring/sp-roundtrip")
    obs = _recorded_obs(layout).float()
    with torch.no_grad():
        p_orig = torch.softmax(original(obs)[0], -1)
        p_imp = torch.softmax(imported(obs)[0], -1)
        assert (imported(obs)[1] - original(obs)[1]).abs().max() < 1e-4
    assert obs.shape[0] == 1000 and (p_orig - p_imp).abs().max() < 1e-5
    j_orig = score_units(original, layout, TINY_ATTACK).scores
    j_imp = score_units(imported, layout, TINY_ATTACK).scores
    assert torch.allclose(j_orig, j_imp, rtol=1e-4, atol=1e-7)
    a = evaluate(original, layout, games=8, steps=200, seed=3)
    b = evaluate(imported, layout, games=8, steps=200, seed=3)
    assert a.scores == b.scores


def test_channels_last_policy_without_value_is_imported_attacked_and_evaluated(tmp_path):
    layout = load_layout("cramped_room")
    path = _channels_last_onnx(tmp_path, layout)
    with pytest.raises(Refused, match="try the other --obs-layout"):
        import_agent(path, layout="cramped_room", name="cl")
    assert _stored() == []
    options = ImportOptions(obs_layout="channels-last", output="probs")
    row = import_agent(path, layout="cramped_room", name="cl", options=options)
    assert row["network"]["value_output"] is None and row["network"]["obs_layout"] == "channels-last"
    model, meta = load_agent("cramped_room/cl")
    assert not model.has_value
    result = attack_model(model, layout, TINY_ATTACK, agent_id="cramped_room/cl", meta=meta)
    finite = [u.j for u in result.units if u.j is not None]
    assert len(finite) == len(result.units) and any(j != 0 for j in finite)
    assert result.methods["first-order"].evaluation is not None
    assert evaluate(model, layout, games=2, steps=30).games == 2


@pytest.mark.parametrize("case, message", [
    ("wrong-layout", "layouts differ in size"),
    ("wrong-shape", "action outputs"),
    ("not-probs", "not a distribution"),
    ("nan", "not finite"),
    ("truncated", "ONNX"),
    ("oversized", "limit"),
    ("unsupported", "Loop"),
])
def test_bad_onnx_files_are_refused_and_nothing_is_stored(tmp_path, case, message, monkeypatch):
    from onnx import TensorProto, helper

    from core.agents.imports import importer
    from core.agents.imports.onnx_export import export_module

    layout = load_layout("cramped_room")
    path = tmp_path / "bad.onnx"
    if case == "wrong-layout":
        export_module(ChannelsLastPolicy(5, 5), torch.zeros(2, 5, 5, 26), path, output_names=("probs",))
        options = ImportOptions(obs_layout="channels-last", output="probs")
    else:
        path = _channels_last_onnx(tmp_path, layout)
        options = ImportOptions(obs_layout="channels-last", output="logits")
    if case in ("wrong-shape", "not-probs"):
        torch.manual_seed(0)
        actions = 4 if case == "wrong-shape" else 6
        module = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(26 * layout.height * layout.width, actions))
        export_module(module, torch.zeros(2, 26, layout.height, layout.width), path)
        options = ImportOptions(output="logits" if case == "wrong-shape" else "probs")
    elif case == "nan":
        class Nan(torch.nn.Module):
            def forward(self, obs):
                return obs.flatten(1)[:, :6] * float("nan")
        export_module(Nan(), torch.zeros(2, 26, layout.height, layout.width), path)
        options = ImportOptions()
    elif case == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif case == "oversized":
        monkeypatch.setattr(importer, "MAX_ONNX_BYTES", 1000)
    elif case == "unsupported":
        body = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "body",
                                 [helper.make_tensor_value_info("x", TensorProto.FLOAT, None)],
                                 [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)])
        graph = helper.make_graph(
            [helper.make_node("Loop", ["", "cond", "obs"], ["out"], body=body)], "g",
            [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 26, 4, 5])],
            [helper.make_tensor_value_info("out", TensorProto.FLOAT, ["N", 26, 4, 5])],
            [helper.make_tensor("cond", TensorProto.BOOL, [], [True])])
        path.write_bytes(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString())
        options = ImportOptions()
    with pytest.raises(Refused, match=message):
        import_agent(path, layout="cramped_room", name="bad", options=options)
    assert _stored() == []


@pytest.mark.slow
def test_bat_defends_a_value_less_onnx_agent_and_the_result_is_an_onnx_agent(tmp_path):
    """BAT on an imported policy-only graph: the student gets a critic, the defended agent is stored beside its
    teacher in the user root as an ONNX agent, reloads with the same outputs and exports to ONNX again."""
    import onnxruntime

    from core.agents.imports.export import export_agent
    from core.defense.config import DefenseSpec, KickstartConfig
    from core.defense.jobs import run

    layout = load_layout("coordination_ring")
    import_agent(_channels_last_onnx(tmp_path, layout), layout="coordination_ring", name="cl",
                 options=ImportOptions(obs_layout="channels-last", output="probs"))
    spec = DefenseSpec(
        method="bat", agent="coordination_ring/cl", steps=4 * 20 * 2, attack_states=2, random_states=1,
        kickstart=KickstartConfig(trajectories=4, trajectory_steps=40, epochs=2, batch_size=64),
        attack=AttackConfig(trajectories=2, trajectory_steps=40),
        ppo={"num_envs": 4, "rollout_steps": 20, "horizon": 40}, eval_games=2, eval_steps=20)
    new_id = run(spec, job_dir=tmp_path / "job")
    assert new_id == "coordination_ring/bat_cl-s0"
    assert (user_agents_root() / "coordination_ring" / "bat_cl-s0.onnx").is_file()
    defended, meta = load_agent(new_id)
    assert meta["format"] == "onnx" and meta["network"]["critic"] and defended.has_value
    teacher, _ = load_agent("coordination_ring/cl")
    obs = _recorded_obs(layout, 40).float()
    with torch.no_grad():
        assert not torch.allclose(defended(obs)[0], teacher(obs)[0])  # fine-tuned
        moved = torch.softmax(defended(obs)[0], -1)
    out = export_agent(new_id, tmp_path / "defended.onnx")
    session = onnxruntime.InferenceSession(str(out))
    probs = session.run(None, {session.get_inputs()[0].name: obs.permute(0, 2, 3, 1).numpy()})[0]
    assert abs(torch.from_numpy(probs) - moved).max() < 1e-5


def _batlab(*args: str, pythonpath: str | None = None):
    import os
    import subprocess

    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join([pythonpath, env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=300,
                          env=env, check=False)


@pytest.mark.slow
def test_cli_imports_exports_and_runs_foreign_agents(tmp_path, byo_path):
    layout = load_layout("cramped_room")
    path = _channels_last_onnx(tmp_path, layout)
    bad = _batlab("agents", "import", str(path), "--layout", "cramped_room", "--name", "cl")
    assert bad.returncode == 2 and "try the other --obs-layout" in bad.stderr and _stored() == []
    done = _batlab("agents", "import", str(path), "--layout", "cramped_room", "--name", "cl",
                   "--obs-layout", "channels-last", "--output", "probs")
    assert done.returncode == 0, done.stderr
    assert "imported cramped_room/cl (onnx)" in done.stdout
    out = tmp_path / "again.onnx"
    assert _batlab("agents", "export", "cramped_room/cl", "--out", str(out)).returncode == 0 and out.is_file()
    import_python_agent("byo_agents:make_scripted_agent", layout="cramped_room", name="scripted", allow_code=True)
    run = ["evaluate", "--agent", "cramped_room/scripted", "--games", "2", "--steps", "40", "--json"]
    blocked = _batlab(*run, pythonpath=str(DATA))
    assert blocked.returncode == 2 and "--allow-code" in blocked.stderr
    allowed = _batlab("--allow-code", *run, pythonpath=str(DATA))
    assert allowed.returncode == 0 and json.loads(allowed.stdout)["mean"] > 0
