"""The ONNX converter against onnxruntime (an independent implementation of the same graphs), op by op and on whole
policies exported from torch; its refusals; batlab's ONNX exporter read back by both."""

from __future__ import annotations

import copy
import functools
import io
import pickle

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from core.agents.imports.onnx_export import actor_critic_to_onnx, export_actor_critic, export_module
from core.agents.imports.onnx_graph import SUPPORTED_OPS, convert, load_onnx_bytes
from core.agents.network import ActorCritic, NetworkConfig
from core.errors import Refused

RNG = np.random.default_rng(0)
X4 = RNG.standard_normal((2, 3, 4, 5)).astype(np.float32)
POSITIVE = (np.abs(X4) + 0.1).astype(np.float32)
INTS = RNG.integers(-7, 8, size=(2, 3, 4, 5)).astype(np.int64)
BOOLS = RNG.random((2, 3, 4, 5)) < 0.5
MAX_BYTES = 10_000_000


def _floats(*shape: int) -> np.ndarray:
    return RNG.standard_normal(shape).astype(np.float32)


def _i64(*values: int) -> np.ndarray:
    return np.array(values, dtype=np.int64)


def _model(nodes: list[onnx.NodeProto], inputs: dict[str, np.ndarray], initializers: dict[str, np.ndarray] | None = None,
           outputs: list[str] | None = None, opset: int = 17) -> onnx.ModelProto:
    """A checked one-graph model; the outputs' types come from onnx's shape inference."""
    graph_inputs = [helper.make_tensor_value_info(name, helper.np_dtype_to_tensor_dtype(a.dtype), a.shape)
                    for name, a in inputs.items()]
    graph = helper.make_graph(
        nodes, "case", graph_inputs, [helper.make_empty_tensor_value_info(n) for n in outputs or nodes[-1].output],
        initializer=[numpy_helper.from_array(a, name) for name, a in (initializers or {}).items()])
    opsets = [helper.make_opsetid("", opset)]
    model = onnx.shape_inference.infer_shapes(
        helper.make_model(graph, opset_imports=opsets, ir_version=helper.find_min_ir_version_for(opsets)))
    del model.graph.value_info[:]
    onnx.checker.check_model(model)
    return model


def _runtime(model: onnx.ModelProto, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, feeds)


def _ours(model: onnx.ModelProto, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    module = convert(model)
    with torch.no_grad():
        return [t.numpy() for t in module(*(torch.from_numpy(feeds[name]) for name in module.input_names))]


N = helper.make_node


def _case(case_id: str, nodes, inputs, initializers=None, outputs=None, opset=17):
    return pytest.param(nodes, inputs, initializers, outputs, opset, id=case_id)


def _unary(op: str, x: np.ndarray = X4, opset: int = 17, **attrs):
    return _case(f"{op}{attrs or ''}-{opset}", [N(op, ["x"], ["y"], **attrs)], {"x": x}, opset=opset)


def _binary(op: str, a: np.ndarray, b: np.ndarray):
    return _case(f"{op}-{a.dtype}", [N(op, ["a", "b"], ["y"])], {"a": a, "b": b})


CASES = [
    *(_unary(op) for op in ("Relu", "Tanh", "Sigmoid", "Neg", "Abs", "Exp", "Erf", "Softplus", "Softsign",
                            "HardSwish", "Identity", "Dropout", "Selu", "HardSigmoid")),
    *(_unary(op, POSITIVE) for op in ("Log", "Sqrt", "Reciprocal")),
    _unary("LeakyRelu", alpha=0.2), _unary("LeakyRelu"), _unary("Elu", alpha=0.7), _unary("Celu", alpha=1.3),
    _unary("Selu", alpha=1.5, gamma=0.9), _unary("HardSigmoid", alpha=0.3, beta=0.4),
    _unary("Gelu", opset=20), _unary("Gelu", opset=20, approximate="tanh"), _unary("Not", BOOLS),
    _unary("Dropout", opset=12), _unary("Softmax", axis=1), _unary("LogSoftmax"),
    _unary("Softmax", opset=11), _unary("LogSoftmax", opset=11, axis=2),  # before 13: over axis.. as one
    _unary("Transpose", perm=[0, 2, 3, 1]), _unary("Transpose"), _unary("Flatten", axis=2), _unary("Flatten", axis=-1),
    _unary("Flatten", axis=0), _unary("Shape"), _unary("Shape", opset=15, start=1, end=-1), _unary("Size"),
    _unary("GlobalAveragePool"), _unary("GlobalMaxPool"), _unary("Cast", opset=19, to=TensorProto.INT32),
    _unary("Cast", INTS, opset=21, to=TensorProto.FLOAT), _unary("Cast", X4, opset=13, to=TensorProto.DOUBLE),
    _unary("ReduceMean", axes=[1, -1]), _unary("ReduceMax", keepdims=0, axes=[2]), _unary("ReduceMin"),
    _unary("ReduceSum", opset=11, axes=[0, 2], keepdims=0), _unary("Squeeze", X4[:1, :, :1], opset=11, axes=[0, 2]),
    _unary("Squeeze", X4[:1, :, :1]), _unary("Unsqueeze", opset=11, axes=[0, -1]),
    _unary("MaxPool", kernel_shape=[2, 2], strides=[2, 2]), _unary("MaxPool", kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
    _unary("MaxPool", kernel_shape=[2, 2], strides=[2, 2], ceil_mode=1),
    _unary("MaxPool", kernel_shape=[2, 2], dilations=[2, 2], pads=[0, 1, 1, 0]),
    _unary("MaxPool", kernel_shape=[2, 3], strides=[2, 2], auto_pad="SAME_UPPER"),
    _unary("AveragePool", kernel_shape=[2, 2]), _unary("AveragePool", kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
    _unary("AveragePool", kernel_shape=[3, 3], pads=[1, 0, 0, 1], count_include_pad=1),
    _unary("AveragePool", kernel_shape=[2, 3], strides=[2, 2], auto_pad="SAME_LOWER"),
    _binary("Add", X4, _floats(5)), _binary("Sub", X4, _floats(4, 1)), _binary("Mul", X4, _floats(1, 3, 1, 1)),
    _binary("Div", X4, POSITIVE), _binary("Div", INTS, np.where(INTS == 0, 3, INTS)[::-1].copy()),
    _binary("Pow", POSITIVE, _floats(5)), _binary("Add", INTS, _i64(1, 2, 3, 4, 5)),
    *(_binary(op, X4, np.zeros(5, np.float32)) for op in ("Equal", "Greater", "Less", "GreaterOrEqual", "LessOrEqual")),
    _binary("Equal", INTS, INTS[:, :1]), _binary("And", BOOLS, BOOLS[::-1].copy()), _binary("Or", BOOLS, BOOLS[:1]),
    _binary("MatMul", X4, _floats(5, 2)), _binary("MatMul", _floats(3, 4), _floats(4, 6)),
    _binary("PRelu", X4, _floats(3, 1, 1)), _binary("CastLike", INTS, X4),
    _case("Where", [N("Where", ["c", "a", "b"], ["y"])], {"c": BOOLS, "a": X4, "b": _floats(5)}),
    *(_case(op, [N(op, ["a", "b", "c"], ["y"])], {"a": X4, "b": _floats(5), "c": _floats(4, 1)})
      for op in ("Max", "Min", "Sum", "Mean")),
    _case("Clip", [N("Clip", ["x", "lo", "hi"], ["y"])], {"x": X4}, {"lo": np.float32(-0.5), "hi": np.float32(0.7)},
          opset=13),
    _case("Clip-max-only", [N("Clip", ["x", "", "hi"], ["y"])], {"x": X4}, {"hi": np.float32(0.1)}),
    _case("Gemm", [N("Gemm", ["a", "b", "c"], ["y"], transB=1)], {"a": _floats(3, 4)}, {"b": _floats(6, 4),
                                                                                       "c": _floats(6)}),
    _case("Gemm-transA-alpha-beta", [N("Gemm", ["a", "b", "c"], ["y"], transA=1, alpha=0.5, beta=2.0)],
          {"a": _floats(4, 3)}, {"b": _floats(4, 6), "c": _floats(3, 1)}),
    _case("Gemm-no-C", [N("Gemm", ["a", "b"], ["y"])], {"a": _floats(3, 4)}, {"b": _floats(4, 6)}),
    _case("Conv-pads-stride-dilation", [N("Conv", ["x", "w", "b"], ["y"], pads=[1, 2, 1, 2], strides=[2, 1],
                                          dilations=[1, 2])], {"x": X4}, {"w": _floats(4, 3, 3, 3), "b": _floats(4)}),
    _case("Conv-group", [N("Conv", ["x", "w"], ["y"], group=3, kernel_shape=[3, 3], pads=[1, 1, 1, 1])],
          {"x": X4}, {"w": _floats(6, 1, 3, 3)}),
    _case("Conv-same-upper", [N("Conv", ["x", "w"], ["y"], auto_pad="SAME_UPPER", strides=[2, 2])], {"x": X4},
          {"w": _floats(2, 3, 2, 4)}),
    _case("Conv-same-lower", [N("Conv", ["x", "w"], ["y"], auto_pad="SAME_LOWER")], {"x": X4}, {"w": _floats(2, 3, 2, 2)}),
    _case("Conv-valid", [N("Conv", ["x", "w"], ["y"], auto_pad="VALID")], {"x": X4}, {"w": _floats(2, 3, 3, 3)}),
    _case("Conv1d-asymmetric", [N("Conv", ["x", "w"], ["y"], pads=[0, 2])], {"x": X4[:, :, 0].copy()}, {"w": _floats(2, 3, 3)}),
    _case("BatchNormalization", [N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"], epsilon=1e-3)], {"x": X4},
          {"s": _floats(3), "b": _floats(3), "m": _floats(3), "v": np.abs(_floats(3)) + 0.5}, opset=15),
    _case("LayerNormalization", [N("LayerNormalization", ["x", "s", "b"], ["y"])], {"x": X4},
          {"s": _floats(5), "b": _floats(5)}),
    _case("LayerNormalization-axis1", [N("LayerNormalization", ["x", "s"], ["y"], axis=1, epsilon=1e-3)], {"x": X4},
          {"s": _floats(3, 4, 5)}),
    _case("Reshape", [N("Reshape", ["x", "shape"], ["y"])], {"x": X4}, {"shape": _i64(0, -1, 5)}),
    _case("Squeeze-13", [N("Squeeze", ["x", "axes"], ["y"])], {"x": X4[:1, :, :1]}, {"axes": _i64(-2)}, opset=13),
    _case("Unsqueeze-13", [N("Unsqueeze", ["x", "axes"], ["y"])], {"x": X4}, {"axes": _i64(1, 5)}, opset=13),
    _case("ReduceSum-13", [N("ReduceSum", ["x", "axes"], ["y"])], {"x": X4}, {"axes": _i64(1)}, opset=13),
    _case("ReduceMean-18", [N("ReduceMean", ["x", "axes"], ["y"], keepdims=0)], {"x": X4}, {"axes": _i64(2, 3)},
          opset=18),
    _case("ReduceMax-18-noop", [N("ReduceMax", ["x"], ["y"], noop_with_empty_axes=1)], {"x": X4}, opset=18),
    _case("Concat", [N("Concat", ["a", "b"], ["y"], axis=1)], {"a": X4, "b": X4[:, :2]}),
    _case("Concat-shapes", [N("Concat", ["a", "b"], ["y"], axis=-1)], {"a": _i64(2, 3), "b": _i64(-1)}),
    _case("Split-11", [N("Split", ["x"], ["y", "z"], axis=1, split=[1, 2])], {"x": X4}, outputs=["y", "z"], opset=11),
    _case("Split-13", [N("Split", ["x", "s"], ["y", "z"], axis=-1)], {"x": X4}, {"s": _i64(3, 2)}, ["y", "z"], 13),
    _case("Split-13-equal", [N("Split", ["x"], ["y", "z"], axis=2)], {"x": X4}, outputs=["y", "z"], opset=13),
    _case("Split-18-uneven", [N("Split", ["x"], ["y", "z", "w"], axis=3, num_outputs=3)], {"x": X4},
          outputs=["y", "z", "w"], opset=18),
    _case("Slice", [N("Slice", ["x", "st", "en"], ["y"])], {"x": X4}, {"st": _i64(0, 1), "en": _i64(1, 100)}),
    _case("Slice-steps", [N("Slice", ["x", "st", "en", "ax", "sp"], ["y"])], {"x": X4},
          {"st": _i64(-1, 0), "en": _i64(-(2 ** 63), 2 ** 63 - 1), "ax": _i64(3, -2), "sp": _i64(-2, 3)}),
    _case("Gather-scalar", [N("Shape", ["x"], ["s"]), N("Gather", ["s", "i"], ["y"])], {"x": X4},
          {"i": np.array(0, np.int64)}),
    _case("Gather-axis1", [N("Gather", ["x", "i"], ["y"], axis=1)], {"x": X4}, {"i": _i64(2, -1, 0, 1).reshape(2, 2)}),
    _case("ConstantOfShape", [N("ConstantOfShape", ["s"], ["y"], value=numpy_helper.from_array(_i64(7)))], {},
          {"s": _i64(2, 3)}),
    _case("ConstantOfShape-default", [N("Shape", ["x"], ["s"]), N("ConstantOfShape", ["s"], ["y"])], {"x": X4}),
    _case("Expand", [N("Expand", ["x", "s"], ["y"])], {"x": _floats(3, 1)}, {"s": _i64(2, 1, 4)}),
    _case("Tile", [N("Tile", ["x", "r"], ["y"])], {"x": X4}, {"r": _i64(1, 2, 1, 3)}),
    _case("Pad", [N("Pad", ["x", "p", "v"], ["y"])], {"x": X4}, {"p": _i64(0, 0, 1, 2, 0, 1, 0, 1),
                                                                  "v": np.float32(0.5)}),
    _case("Pad-crop", [N("Pad", ["x", "p"], ["y"])], {"x": X4}, {"p": _i64(0, 0, -1, 1, 0, 0, 0, -2)}),
    _case("Pad-axes-18", [N("Pad", ["x", "p", "", "a"], ["y"])], {"x": X4}, {"p": _i64(1, 2, 0, 1), "a": _i64(-1, 1)},
          opset=18),
    _case("Constant", [N("Constant", [], ["c"], value=numpy_helper.from_array(_floats(5))),
                       N("Constant", [], ["d"], value_floats=[1.0, 2.0, 3.0, 4.0, 5.0]),
                       N("Constant", [], ["s"], value_ints=[2, -1]), N("Add", ["x", "c"], ["e"]),
                       N("Mul", ["e", "d"], ["f"]), N("Reshape", ["f", "s"], ["y"])], {"x": X4}),
]


@pytest.mark.parametrize("nodes, inputs, initializers, outputs, opset", CASES)
def test_each_operator_matches_onnxruntime(nodes, inputs, initializers, outputs, opset) -> None:
    model = _model(nodes, inputs, initializers, outputs, opset)
    expected, ours = _runtime(model, inputs), _ours(model, inputs)
    assert len(ours) == len(expected)
    for got, want in zip(ours, expected):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5)


def test_every_supported_operator_has_a_case() -> None:
    covered = {node.op_type for param in CASES for node in param.values[0]}
    assert SUPPORTED_OPS - covered == set()
    assert {"Conv", "Gemm", "MatMul", "Cast", "Squeeze", "Unsqueeze", "Constant", "Shape", "Gather"} <= SUPPORTED_OPS


# ---------------------------------------------------------------------------------------------- whole policies


class ChannelsLastCNN(nn.Module):
    """Another architecture: (N, H, W, 26) observations, probabilities out, no value head, dynamic-batch reshape."""

    def __init__(self, height: int = 5, width: int = 5):
        super().__init__()
        self.conv = nn.Conv2d(26, 8, 3, padding=1)
        self.norm = nn.BatchNorm2d(8)
        self.pool = nn.MaxPool2d(2, stride=1)
        self.dense = nn.Linear(8 * (height - 1) * (width - 1), 6)
        self.dropout = nn.Dropout(0.3)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.norm(self.conv(obs.permute(0, 3, 1, 2))))
        x = self.pool(nn.functional.elu(x))
        return torch.softmax(self.dense(self.dropout(x.reshape(x.shape[0], -1))), dim=-1)


def _mlp() -> nn.Module:
    return nn.Sequential(nn.Flatten(), nn.Linear(26 * 25, 32), nn.Tanh(), nn.Linear(32, 6))


def _observations(batch: int, channels_last: bool = False) -> torch.Tensor:
    obs = (torch.rand(batch, 26, 5, 5) < 0.1).float()
    return obs.permute(0, 2, 3, 1).contiguous() if channels_last else obs


def _exported(tmp_path, name: str) -> tuple[nn.Module, onnx.ModelProto, bool, tuple[str, ...]]:
    torch.manual_seed(1)
    if name == "actor_critic":
        module = ActorCritic(NetworkConfig(height=5, width=5)).eval()
        export_actor_critic(module, tmp_path / "agent.onnx")
        return module, load_onnx_bytes((tmp_path / "agent.onnx").read_bytes(), max_bytes=MAX_BYTES), False, ()
    module = (_mlp() if name == "mlp" else ChannelsLastCNN()).eval()
    if name == "cnn":  # trained-looking statistics, so that BatchNormalization matters
        module.norm.running_mean.uniform_(-1, 1)
        module.norm.running_var.uniform_(0.5, 2)
    channels_last = name == "cnn"
    output_names = ("probs",) if channels_last else ("logits",)
    export_module(module, _observations(3, channels_last), tmp_path / "agent.onnx", output_names=output_names)
    model = load_onnx_bytes((tmp_path / "agent.onnx").read_bytes(), max_bytes=MAX_BYTES)
    return module, model, channels_last, output_names


@pytest.mark.parametrize("name", ["mlp", "cnn", "actor_critic"])
def test_exported_policies_match_onnxruntime_and_torch(tmp_path, name: str) -> None:
    module, model, channels_last, _ = _exported(tmp_path, name)
    converted = convert(model)
    assert converted.input_names == ["obs"] and converted.input_shapes[0][0] is None
    for batch in (1, 7):
        obs = _observations(batch, channels_last)
        with torch.no_grad():
            ours, reference = converted(obs), module(obs)
        reference = reference if isinstance(reference, tuple) else (reference,)
        runtime = _runtime(model, {"obs": obs.numpy()})
        assert len(ours) == len(reference) == len(runtime)
        for got, want, other in zip(ours, reference, runtime):
            assert got.shape == want.shape
            torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
            np.testing.assert_allclose(got.numpy(), other, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", ["mlp", "cnn", "actor_critic"])
def test_gradients_flow_to_the_input_and_the_weights(tmp_path, name: str) -> None:
    module, model, channels_last, _ = _exported(tmp_path, name)
    converted = convert(model)
    obs = _observations(4, channels_last).requires_grad_(True)
    first = converted(obs)[0]
    objective = (first * torch.linspace(-1, 1, first.shape[-1])).sum()  # probabilities sum to 1: weight them
    grad_obs, *grad_weights = torch.autograd.grad(objective, [obs, *converted.weights.values()], allow_unused=True)
    expected = torch.autograd.grad((module(obs)[0] if name == "actor_critic" else module(obs)).mul(
        torch.linspace(-1, 1, first.shape[-1])).sum(), obs)[0]
    assert torch.isfinite(grad_obs).all() and grad_obs.abs().sum() > 0
    torch.testing.assert_close(grad_obs, expected, atol=1e-5, rtol=1e-4)
    assert any(g is not None and g.abs().sum() > 0 for g in grad_weights)


def test_actor_critic_export_layout_and_names(tmp_path) -> None:
    net = ActorCritic(NetworkConfig(height=4, width=6))
    model = actor_critic_to_onnx(net)
    converted = convert(model)
    assert converted.input_shapes == [(None, 26, 4, 6)]
    assert converted.output_names == ["logits", "value"] and converted.output_shapes == [(None, 6), (None,)]
    assert "conv1.weight" in converted.initializer_names.values()
    assert "value_axes" not in converted.initializer_names.values()  # integer initializers are buffers
    ints = (torch.rand(3, 26, 4, 6) < 0.1).to(torch.int8)  # the simulator's observations are integers
    with torch.no_grad():
        torch.testing.assert_close(converted(ints)[0], net(ints.float())[0], atol=1e-5, rtol=1e-5)


def test_to_onnx_carries_changed_parameters(tmp_path) -> None:
    net = ActorCritic(NetworkConfig(height=5, width=5))
    converted = convert(actor_critic_to_onnx(net))
    key = next(k for k, v in converted.initializer_names.items() if v == "logits_head.bias")
    obs = _observations(5)
    before = _runtime(converted.to_onnx(), {"obs": obs.numpy()})[0]
    with torch.no_grad():
        converted.weights[key] += torch.arange(6.0)
    saved = converted.to_onnx()
    onnx.checker.check_model(saved)
    after = _runtime(saved, {"obs": obs.numpy()})[0]
    np.testing.assert_allclose(after - before, np.tile(np.arange(6.0), (5, 1)), atol=1e-5)
    with torch.no_grad():
        np.testing.assert_allclose(converted(obs)[0].numpy(), after, atol=1e-5)


@pytest.mark.slow
def test_torch_dynamo_exports_convert(tmp_path) -> None:
    """What torch.onnx.export writes by default (the torch.export-based exporter, onnxscript)."""
    pytest.importorskip("onnxscript")
    torch.manual_seed(2)
    for module, channels_last, outputs in ((ActorCritic(NetworkConfig(5, 5)), False, ("logits", "value")),
                                           (ChannelsLastCNN(), True, ("probs",))):
        path = tmp_path / "dynamo.onnx"
        export_module(module, _observations(3, channels_last), path, output_names=outputs, dynamo=True)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["dynamo.onnx"]  # no external data file
        model = load_onnx_bytes(path.read_bytes(), max_bytes=MAX_BYTES)
        converted = convert(model)
        for batch in (1, 7):
            obs = _observations(batch, channels_last)
            with torch.no_grad():
                reference = module.eval()(obs)
                reference = reference if isinstance(reference, tuple) else (reference,)
                for got, want in zip(converted(obs), reference, strict=True):
                    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


# ---------------------------------------------------------------------------------------------- refusals


def test_unsupported_operators_are_all_named() -> None:
    body = helper.make_graph([N("Identity", ["c"], ["c_out"]), N("Identity", ["v"], ["v_out"])], "body",
                             [helper.make_tensor_value_info(n, t, s) for n, t, s in
                              (("i", TensorProto.INT64, []), ("c", TensorProto.BOOL, []), ("v", TensorProto.FLOAT, [2]))],
                             [helper.make_tensor_value_info("c_out", TensorProto.BOOL, []),
                              helper.make_tensor_value_info("v_out", TensorProto.FLOAT, [2])])
    nodes = [N("MyOp", ["x"], ["a"], domain="com.example"), N("Loop", ["n", "", "a"], ["b"], body=body),
             N("NonMaxSuppression", ["boxes", "scores"], ["keep"]), N("Relu", ["b"], ["y"])]
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info(n, TensorProto.FLOAT, None)
                                           for n in ("x", "boxes", "scores")] +
                              [helper.make_tensor_value_info("n", TensorProto.INT64, [])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, None),
                               helper.make_tensor_value_info("keep", TensorProto.INT64, None)])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17), helper.make_opsetid("com.example", 1)])
    with pytest.raises(Refused, match="unsupported ONNX operators") as err:
        convert(model)
    for name in ("com.example::MyOp", "Loop", "NonMaxSuppression"):
        assert name in str(err.value)
    assert "Relu" not in str(err.value)


def test_model_local_functions_and_out_of_range_opsets_are_refused() -> None:
    function = helper.make_function("local", "Twice", ["x"], ["y"], [N("Add", ["x", "x"], ["y"])],
                                    [helper.make_opsetid("", 17)])
    model = _model([N("Relu", ["x"], ["y"])], {"x": X4})
    model.functions.append(function)
    model.graph.node.append(N("Twice", ["y"], ["z"], domain="local"))
    with pytest.raises(Refused, match=r"local::Twice.*functions are not supported: Twice"):
        convert(model)
    with pytest.raises(Refused, match="opset 9"):
        convert(_model([N("Relu", ["x"], ["y"])], {"x": X4}, opset=9))


@pytest.mark.parametrize("node, message", [
    (N("Pad", ["x", "p"], ["y"], mode="reflect"), "Pad mode 'reflect'"),
    (N("Dropout", ["x"], ["y", "mask"]), "mask output is used"),
    (N("Cast", ["x"], ["y"], to=TensorProto.STRING), "STRING is not supported"),
    (N("AveragePool", ["x"], ["y"], kernel_shape=[2, 2], ceil_mode=1), "ceil_mode"),
])
def test_unsupported_attributes_are_refused_by_node(node, message) -> None:
    pads = {"p": _i64(0, 0, 1, 1, 0, 0, 1, 1)} if node.op_type == "Pad" else None
    with pytest.raises(Refused, match=f"{node.op_type} node .*{message}"):
        convert(_model([node], {"x": X4}, pads, outputs=list(node.output)))


@functools.cache
def _valid_bytes() -> bytes:
    return actor_critic_to_onnx(ActorCritic(NetworkConfig(height=5, width=5))).SerializeToString()


def _torch_save_bytes() -> bytes:
    buffer = io.BytesIO()
    torch.save(ActorCritic(NetworkConfig(height=5, width=5)).state_dict(), buffer)
    return buffer.getvalue()


def _external_data_bytes() -> bytes:
    model = actor_critic_to_onnx(ActorCritic(NetworkConfig(height=5, width=5)))
    tensor = model.graph.initializer[0]
    tensor.ClearField("raw_data")
    tensor.data_location = TensorProto.EXTERNAL
    tensor.external_data.add(key="location", value="weights.bin")
    return model.SerializeToString()


@pytest.mark.parametrize("data, message", [
    (b"", "empty"),
    (_valid_bytes()[:200], "not an ONNX model"),
    (_valid_bytes()[: len(_valid_bytes()) // 2], "not an ONNX model"),
    (_valid_bytes()[:-9], "ONNX"),
    (pickle.dumps({"weights": [1.0, 2.0]}), "pickle"),
    (_torch_save_bytes(), "zip archive holding a pickle"),
    (b"PK\x03\x04" + b"\x00" * 40, "zip archive"),
    (onnx.ModelProto(ir_version=8).SerializeToString(), "no graph"),
    (b"\xff" * 64, "not an ONNX model"),
    (_external_data_bytes(), "external data"),
])
def test_bad_files_are_refused(data: bytes, message: str) -> None:
    with pytest.raises(Refused, match=message):
        load_onnx_bytes(data, max_bytes=MAX_BYTES)


def test_size_limit() -> None:
    data = _valid_bytes()
    assert load_onnx_bytes(data, max_bytes=len(data)).graph.name == "batlab_actor_critic"
    with pytest.raises(Refused, match="more than the limit"):
        load_onnx_bytes(data, max_bytes=len(data) - 1)


def test_graphs_that_fail_on_the_input_or_ask_for_huge_tensors_are_refused_by_node() -> None:
    fixed_batch = convert(_model([N("Reshape", ["x", "s"], ["y"], name="flat")], {"x": X4}, {"s": _i64(2, 60)}))
    assert fixed_batch(torch.from_numpy(X4))[0].shape == (2, 60)
    with pytest.raises(Refused, match="fails at Reshape node 'flat'"):
        fixed_batch(torch.from_numpy(X4[:1]))
    bomb = convert(_model([N("ConstantOfShape", ["s"], ["y"])], {}, {"s": _i64(100_000, 100_000)}))
    with pytest.raises(Refused, match="fails at ConstantOfShape.*more than"):
        bomb()
    broadcast = convert(_model([N("Add", ["a", "b"], ["y"])], {"a": _floats(20_000, 1), "b": _floats(1, 20_000)}))
    with pytest.raises(Refused, match="fails at Add.*more than"):
        broadcast(torch.zeros(20_000, 1), torch.zeros(1, 20_000))


def test_a_converted_module_copies_and_reloads(tmp_path) -> None:
    """BAT keeps a frozen teacher copy and checkpoints hold state dicts: both must work on a converted module."""
    converted = convert(actor_critic_to_onnx(ActorCritic(NetworkConfig(height=5, width=5))))
    teacher = copy.deepcopy(converted)
    with torch.no_grad():
        converted.weights["logits_head_bias"] += 1.0
    obs = _observations(3)
    with torch.no_grad():
        torch.testing.assert_close(converted(obs)[0] - teacher(obs)[0], torch.ones(3, 6))
        teacher.load_state_dict(converted.state_dict())
        torch.testing.assert_close(converted(obs)[0], teacher(obs)[0])
