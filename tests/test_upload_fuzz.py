"""Hostile uploads (issue 27): every upload route fed truncated, corrupted, oversized, deeply nested and wrong-typed
inputs (hypothesis), and ONNX / safetensors files built to be pathological. Each must be refused (4xx with a
reason) within a bounded time, never crash the server (500), and leave nothing stored."""

from __future__ import annotations

import io
import json
import struct
import time

import pytest
import torch
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from onnx import TensorProto, helper
from safetensors.torch import save as save_safetensors

from app.main import create_app
from app.settings import Settings
from core.agents.imports.onnx_export import actor_critic_to_onnx
from core.agents.network import ActorCritic, NetworkConfig
from core.paths import user_root
from core.sim.layouts import load_layout

LAYOUT = "cramped_room"
SECONDS = 10.0  # the most one refused upload may take here
FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
TRIED: dict[str, list[int]] = {}  # status codes of the refusals, by kind (for the count printed by bench load)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """One server for the whole file (the conftest gives the session its own BATLAB_HOME for uploads)."""
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("data"), start_viser=False), jobs=False)
    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


@pytest.fixture(scope="module")
def good_files() -> dict[str, bytes]:
    layout = load_layout(LAYOUT)
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(layout.height, layout.width))
    return {"onnx": actor_critic_to_onnx(model).SerializeToString(),
            "safetensors": save_safetensors({k: v.contiguous() for k, v in model.state_dict().items()})}


def _refused(kind: str, response, started: float) -> None:
    elapsed = time.perf_counter() - started
    TRIED.setdefault(kind, []).append(response.status_code)
    assert response.status_code in (400, 404, 413, 422), (kind, response.status_code, response.text[:300])
    assert response.json()["detail"], kind
    assert elapsed < SECONDS, f"{kind}: refused after {elapsed:.1f} s"


ACCEPTED: list[str] = []  # mutations that left a valid file: real agents, kept apart from the refusals


def _upload(client, data: bytes, filename: str, name: str = "fuzz"):
    started = time.perf_counter()
    response = client.post("/api/agents/import", data={"layout": LAYOUT, "name": name},
                           files={"file": (filename, io.BytesIO(data), "application/octet-stream")})
    return response, started


def _mutated(good: bytes, draw, *, structure: int) -> bytes:
    """Truncated anywhere, bytes flipped or inserted in the first ``structure`` bytes (the header or the graph's
    nodes: flips in the weights' bytes make a valid file with other weights), or random bytes."""
    how = draw(st.sampled_from(("truncate", "flip", "splice", "random")))
    if how == "truncate":
        return good[: draw(st.integers(0, len(good) - 1))]
    if how == "flip":
        data = bytearray(good)
        for _ in range(draw(st.integers(1, 16))):
            data[draw(st.integers(0, structure - 1))] ^= draw(st.integers(1, 255))
        return bytes(data)
    if how == "splice":
        at = draw(st.integers(0, structure))
        return good[:at] + draw(st.binary(min_size=1, max_size=256)) + good[at:]
    return draw(st.binary(min_size=0, max_size=4096))


def _fuzz_upload(client, data: bytes, filename: str, kind: str) -> None:
    name = f"fuzz{len(TRIED.get(kind, [])) + len(ACCEPTED)}"
    response, started = _upload(client, data, filename, name)
    if response.status_code == 201:
        ACCEPTED.append(response.json()["id"])
        return
    _refused(kind, response, started)
    assert not list(user_root().rglob(f"{name}.*")), f"{kind}: a refused upload left files"


@FUZZ
@given(data=st.data())
def test_corrupted_onnx_files_are_refused(client, good_files, data) -> None:
    good = good_files["onnx"]
    _fuzz_upload(client, _mutated(good, data.draw, structure=len(good) // 8), "fuzz.onnx", "onnx")


@FUZZ
@given(data=st.data())
def test_corrupted_safetensors_files_are_refused(client, good_files, data) -> None:
    good = good_files["safetensors"]
    header = 8 + struct.unpack("<Q", good[:8])[0]
    _fuzz_upload(client, _mutated(good, data.draw, structure=header), "fuzz.safetensors", "safetensors")


def _graph(nodes, inputs, outputs, initializers=()) -> bytes:
    graph = helper.make_graph(nodes, "hostile", inputs, outputs, list(initializers))
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


def _pathological_onnx() -> dict[str, bytes]:
    layout = load_layout(LAYOUT)
    obs = helper.make_tensor_value_info("obs", TensorProto.FLOAT, [None, 26, layout.height, layout.width])
    logits = helper.make_tensor_value_info("logits", TensorProto.FLOAT, [None, 6])
    huge = TensorProto(name="w", data_type=TensorProto.FLOAT, dims=[1 << 20, 1 << 20])  # declared, no data
    loop_body = helper.make_graph([], "body", [], [])
    return {
        "unsupported operator": _graph([helper.make_node("Loop", ["obs"], ["logits"], body=loop_body)], [obs],
                                       [logits]),
        "custom domain": _graph([helper.make_node("Evil", ["obs"], ["logits"], domain="com.attacker")], [obs],
                                [logits]),
        "huge declared initializer": _graph([helper.make_node("MatMul", ["obs", "w"], ["logits"])], [obs], [logits],
                                            [huge]),
        "a cycle": _graph([helper.make_node("Relu", ["b"], ["a"]), helper.make_node("Relu", ["a"], ["b"]),
                           helper.make_node("Identity", ["a"], ["logits"])], [obs], [logits]),
        "no output": _graph([helper.make_node("Relu", ["obs"], ["r"])], [obs], []),
        "deep chain": _graph([helper.make_node("Relu", [f"x{i}" if i else "obs"], [f"x{i + 1}"]) for i in range(20_000)]
                             + [helper.make_node("Identity", ["x20000"], ["logits"])], [obs], [logits]),
        "external data": _external_data_graph(obs, logits),
    }


def _external_data_graph(obs, logits) -> bytes:
    weight = TensorProto(name="w", data_type=TensorProto.FLOAT, dims=[26, 6])
    weight.data_location = TensorProto.EXTERNAL
    for key, value in (("location", "../../../../etc/passwd"), ("offset", "0"), ("length", "624")):
        weight.external_data.add(key=key, value=value)
    return _graph([helper.make_node("MatMul", ["obs", "w"], ["logits"])], [obs], [logits], [weight])


@pytest.mark.parametrize("name", list(_pathological_onnx()))
def test_pathological_onnx_graphs_are_refused(client, name: str) -> None:
    response, started = _upload(client, _pathological_onnx()[name], "hostile.onnx")
    _refused("onnx", response, started)
    assert not list(user_root().rglob("fuzz.*"))


def _safetensors(header: dict | bytes, payload: bytes = b"", length: int | None = None) -> bytes:
    raw = header if isinstance(header, bytes) else json.dumps(header).encode()
    return struct.pack("<Q", len(raw) if length is None else length) + raw + payload


@pytest.mark.parametrize(("name", "data"), [
    ("a header length past the file", _safetensors({}, length=1 << 60)),
    ("a huge declared tensor", _safetensors({"conv1.weight": {"dtype": "F32", "shape": [1 << 31, 1 << 31],
                                                              "data_offsets": [0, 16]}}, b"\0" * 16)),
    ("offsets past the data", _safetensors({"conv1.weight": {"dtype": "F32", "shape": [4],
                                                             "data_offsets": [0, 1 << 40]}}, b"\0" * 16)),
    ("a deeply nested header", _safetensors(b"[" * 50_000 + b"]" * 50_000)),
    ("a header that is no JSON", _safetensors(b"\xff\xfe not json")),
    ("a pickle", b"\x80\x04\x95" + b"\0" * 64),
])
def test_pathological_safetensors_are_refused(client, name: str, data: bytes) -> None:
    response, started = _upload(client, data, "hostile.safetensors")
    _refused("safetensors", response, started)


def test_an_upload_over_the_limit_is_refused_unread(client) -> None:
    limit = client.app.state.service.settings.max_upload_bytes
    response, started = _upload(client, b"\0" * (limit + 10), "big.onnx")
    _refused("onnx", response, started)


JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20),
                           lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner,
                                                                                        max_size=5), max_leaves=30)


@FUZZ
@given(text=st.text(max_size=2000) | st.sampled_from(["{" * 5000, "[" * 20000 + "]" * 20000,
                                                      "{'grid': '" + "X" * 60000 + "'}", "__import__('os')"]))
def test_layout_files_are_refused_without_eval(client, text: str) -> None:
    started = time.perf_counter()
    response = client.post("/api/layouts/import", json={"text": text, "name": "fuzzkitchen"})
    _refused("layout", response, started)
    assert not list(user_root().rglob("fuzzkitchen.*"))


@FUZZ
@given(body=JSON_VALUES | st.fixed_dictionaries({"layout": st.sampled_from([LAYOUT, "../x", "nowhere"]),
                                                 "units": JSON_VALUES, "name": JSON_VALUES}))
def test_scenario_imports_are_refused(client, body) -> None:
    started = time.perf_counter()
    response = client.post("/api/scenarios/import", json=body)
    _refused("scenario", response, started)
    assert client.get("/api/scenarios").json() == []


@FUZZ
@given(body=JSON_VALUES.map(lambda v: json.dumps(v).encode()) | st.binary(max_size=2000)
       | st.just(b"[" * 100_000 + b"]" * 100_000))
def test_trajectory_imports_are_refused(client, body: bytes) -> None:
    started = time.perf_counter()
    response = client.post("/api/trajectories/import", content=body, headers={"Content-Type": "application/json"})
    _refused("trajectory", response, started)
    assert client.get("/api/trajectories/1").status_code == 404  # none was ever stored
