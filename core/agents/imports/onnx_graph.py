"""ONNX -> torch: a foreign policy's graph evaluated with torch ops, so attacks and fine-tuning get its gradients.

Our own converter on ``onnx`` alone: onnx2torch 1.5.15 fails on ``Cast`` at opset 19 and imports torchvision, which
does not load with the pinned CPU torch. It reads an explicit operator set, ``SUPPORTED_OPS``, which is also the
safety list: a node of any other operator or of a non-default domain (custom ops, model-local functions, control flow
``If``/``Loop``/``Scan``) is refused, every one of them named in one message. The set covers what MLP and CNN policies
export to (torch's TorchScript and dynamo exporters, tf2onnx, jax2onnx): dense and convolution layers, activations,
normalisation in inference form, pooling, and the shape arithmetic a dynamic batch needs (``Shape``, ``Gather``,
``Concat``, ``Reshape``, ...). Opsets ``MIN_OPSET`` to ``MAX_OPSET`` of the default domain are read, with both forms
of what moved from attributes to inputs (``axes`` of Squeeze/Unsqueeze/ReduceSum at 13 and the other reductions at
18, ``split`` at 13, ``num_outputs`` at 18, Softmax's axis semantics at 13).

Choices: ``Dropout`` is the identity (inference); ``BatchNormalization`` uses its running statistics (training mode
refused); ``Pad`` only in constant mode; ``AveragePool`` without ``ceil_mode`` or dilations; optional outputs that
only training produces (Dropout's mask, MaxPool's indices, BatchNormalization's and LayerNormalization's statistics)
are refused where the graph uses them. Floating-point initializers become ``nn.Parameter`` (PPO can fine-tune them;
running statistics included), integer and bool ones and ``Constant`` nodes buffers.
"""

from __future__ import annotations

import io
import math
import re
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import reduce

import numpy as np
import onnx
import torch
from google.protobuf.message import DecodeError
from onnx import TensorProto, helper, numpy_helper
from torch import nn
from torch.nn import functional as F

from core.errors import Refused

MIN_OPSET = 11
"""Oldest default-domain opset read (Clip's bounds and Pad's pads are inputs from 11 on)."""
MAX_OPSET = 23
"""Newest default-domain opset read; newer ones may change an operator's meaning, so they are refused."""
DEFAULT_DOMAINS = frozenset({"", "ai.onnx"})
MAX_ELEMENTS = 1 << 27
"""Largest tensor an operator that can make big tensors from small inputs (broadcasting, ConstantOfShape, Expand,
Tile, Pad) may produce: 512 MB of float32, far above a policy's needs, so a crafted file cannot exhaust memory."""

# ONNX element types a tensor may have here (others, strings and float8 among them, are refused by name).
_DTYPES: dict[int, torch.dtype] = {
    TensorProto.FLOAT: torch.float32, TensorProto.DOUBLE: torch.float64, TensorProto.FLOAT16: torch.float16,
    TensorProto.INT8: torch.int8, TensorProto.INT16: torch.int16, TensorProto.INT32: torch.int32,
    TensorProto.INT64: torch.int64, TensorProto.UINT8: torch.uint8, TensorProto.BOOL: torch.bool,
}

Tensor = torch.Tensor
Inputs = Sequence[Tensor | None]
Kernel = Callable[[Inputs], Tensor | Sequence[Tensor]]


@dataclass(frozen=True)
class _Node:
    """What a kernel factory may read of one node: its decoded attributes, the opset, which outputs are used."""

    op: str
    attrs: dict[str, object]
    opset: int
    outputs_used: tuple[bool, ...]

    def refuse_used_outputs(self, what: str) -> None:
        if any(self.outputs_used[1:]):
            raise Refused(f"its {what} output is used (only inference is supported)")


_KERNELS: dict[str, Callable[[_Node], Kernel]] = {}


def _kernel(*ops: str):
    def register(factory: Callable[[_Node], Kernel]) -> Callable[[_Node], Kernel]:
        for op in ops:
            _KERNELS[op] = factory
        return factory
    return register


def _ints(tensor: Tensor) -> list[int]:
    return [int(v) for v in tensor.reshape(-1).tolist()]


def _given(xs: Inputs, index: int) -> Tensor | None:
    """Input ``index`` of a node, or None where it is absent (optional inputs may be left out or named '')."""
    return xs[index] if len(xs) > index else None


def _axes(node: _Node, xs: Inputs, index: int) -> list[int] | None:
    """``axes`` as the attribute (older opsets) or as input ``index`` (newer ones); None where neither is given."""
    if "axes" in node.attrs:
        return list(node.attrs["axes"])
    given = _given(xs, index)
    return None if given is None else _ints(given)


def _bounded(*shapes: Sequence[int]) -> list[int]:
    """The broadcast of ``shapes``, refused where it exceeds MAX_ELEMENTS (checked before anything is allocated)."""
    shape = list(torch.broadcast_shapes(*(tuple(s) for s in shapes)))
    if math.prod(shape) > MAX_ELEMENTS:
        raise Refused(f"the graph asks for a tensor of shape {shape}, more than {MAX_ELEMENTS:,} elements")
    return shape


def _dtype(onnx_type: int) -> torch.dtype:
    if onnx_type not in _DTYPES:
        raise Refused(f"ONNX element type {TensorProto.DataType.Name(onnx_type)} is not supported")
    return _DTYPES[onnx_type]


def _tensor(proto: TensorProto) -> Tensor:
    """An ONNX tensor (initializer or attribute) as a torch tensor; external data was refused before."""
    _dtype(proto.data_type)
    return torch.from_numpy(np.array(numpy_helper.to_array(proto), copy=True))


def _attribute(attr: onnx.AttributeProto) -> object:
    if attr.type in (onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS):
        raise Refused(f"attribute {attr.name!r} holds a subgraph (control flow is not supported)")
    if attr.type in (onnx.AttributeProto.SPARSE_TENSOR, onnx.AttributeProto.SPARSE_TENSORS):
        raise Refused(f"attribute {attr.name!r} holds a sparse tensor (not supported)")
    value = helper.get_attribute_value(attr)
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, TensorProto):
        return _tensor(value)
    if isinstance(value, list) and value and isinstance(value[0], bytes):
        return [v.decode() for v in value]
    return value


# ---------------------------------------------------------------------------------------------- elementwise


def _div(a: Tensor, b: Tensor) -> Tensor:
    if a.is_floating_point() or b.is_floating_point():
        return a / b
    return torch.div(a, b, rounding_mode="trunc")  # ONNX integer division truncates, like C


_BINARY: dict[str, Callable[[Tensor, Tensor], Tensor]] = {
    "Add": torch.add, "Sub": torch.sub, "Mul": torch.mul, "Div": _div,
    "Pow": lambda a, b: torch.pow(a, b).to(a.dtype),
    "Equal": torch.eq, "Greater": torch.gt, "Less": torch.lt, "GreaterOrEqual": torch.ge, "LessOrEqual": torch.le,
    "And": torch.logical_and, "Or": torch.logical_or,
}


@_kernel(*_BINARY)
def _binary(node: _Node) -> Kernel:
    fn = _BINARY[node.op]

    def run(xs: Inputs) -> Tensor:
        _bounded(xs[0].shape, xs[1].shape)
        return fn(xs[0], xs[1])
    return run


_SELU_ALPHA, _SELU_GAMMA = 1.67326319217681884765625, 1.05070102214813232421875


def _unary_fn(node: _Node) -> Callable[[Tensor], Tensor]:
    a = node.attrs
    table: dict[str, Callable[[Tensor], Tensor]] = {
        "Relu": F.relu, "Tanh": torch.tanh, "Sigmoid": torch.sigmoid, "Neg": torch.neg, "Abs": torch.abs,
        "Exp": torch.exp, "Log": torch.log, "Sqrt": torch.sqrt, "Reciprocal": torch.reciprocal, "Erf": torch.erf,
        "Softplus": F.softplus, "Softsign": F.softsign, "HardSwish": F.hardswish, "Not": torch.logical_not,
        "Identity": lambda x: x, "Dropout": lambda x: x,
        "LeakyRelu": lambda x: F.leaky_relu(x, float(a.get("alpha", 0.01))),
        "Elu": lambda x: F.elu(x, float(a.get("alpha", 1.0))),
        "Celu": lambda x: F.celu(x, float(a.get("alpha", 1.0))),
        "Selu": lambda x: float(a.get("gamma", _SELU_GAMMA)) * torch.where(
            x > 0, x, float(a.get("alpha", _SELU_ALPHA)) * torch.expm1(x)),
        "HardSigmoid": lambda x: torch.clamp(float(a.get("alpha", 0.2)) * x + float(a.get("beta", 0.5)), 0, 1),
        "Gelu": lambda x: F.gelu(x, approximate=str(a.get("approximate", "none"))),
    }
    return table[node.op]


_UNARY = ("Relu", "Tanh", "Sigmoid", "Neg", "Abs", "Exp", "Log", "Sqrt", "Reciprocal", "Erf", "Softplus", "Softsign",
          "HardSwish", "Not", "Identity", "Dropout", "LeakyRelu", "Elu", "Celu", "Selu", "HardSigmoid", "Gelu")


@_kernel(*_UNARY)
def _unary(node: _Node) -> Kernel:
    if node.op == "Dropout":
        node.refuse_used_outputs("mask")
    if node.op == "Gelu" and node.attrs.get("approximate", "none") not in ("none", "tanh"):
        raise Refused(f"approximate={node.attrs['approximate']!r} is not an ONNX Gelu mode")
    fn = _unary_fn(node)
    return lambda xs: fn(xs[0])


@_kernel("PRelu")
def _prelu(node: _Node) -> Kernel:
    return lambda xs: torch.where(xs[0] < 0, xs[0] * xs[1], xs[0])


@_kernel("Clip")
def _clip(node: _Node) -> Kernel:
    def run(xs: Inputs) -> Tensor:
        low, high = _given(xs, 1), _given(xs, 2)
        return xs[0] if low is None and high is None else torch.clamp(xs[0], min=low, max=high)
    return run


@_kernel("Where")
def _where(node: _Node) -> Kernel:
    def run(xs: Inputs) -> Tensor:
        _bounded(xs[0].shape, xs[1].shape, xs[2].shape)
        return torch.where(xs[0], xs[1], xs[2])
    return run


_VARIADIC: dict[str, Callable[[Sequence[Tensor]], Tensor]] = {
    "Max": lambda xs: reduce(torch.maximum, xs), "Min": lambda xs: reduce(torch.minimum, xs),
    "Sum": lambda xs: reduce(torch.add, xs), "Mean": lambda xs: reduce(torch.add, xs) / len(xs),
}


@_kernel(*_VARIADIC)
def _variadic(node: _Node) -> Kernel:
    fn = _VARIADIC[node.op]

    def run(xs: Inputs) -> Tensor:
        given = [x for x in xs if x is not None]
        _bounded(*(x.shape for x in given))
        return fn(given)
    return run


@_kernel("Cast")
def _cast(node: _Node) -> Kernel:
    dtype = _dtype(int(node.attrs["to"]))  # 'saturate' (opset 19) only concerns float8 types, refused here
    return lambda xs: xs[0].to(dtype)


@_kernel("CastLike")
def _cast_like(node: _Node) -> Kernel:
    return lambda xs: xs[0].to(xs[1].dtype)


# ---------------------------------------------------------------------------------------------- softmax, reductions


@_kernel("Softmax", "LogSoftmax")
def _softmax(node: _Node) -> Kernel:
    fn = torch.softmax if node.op == "Softmax" else torch.log_softmax
    if node.opset >= 13:
        axis = int(node.attrs.get("axis", -1))
        return lambda xs: fn(xs[0], dim=axis)
    axis = int(node.attrs.get("axis", 1))

    def coerced_2d(xs: Inputs) -> Tensor:  # before opset 13: over all dimensions from axis on, as one
        x = xs[0]
        start = axis % x.dim()
        return fn(x.reshape(math.prod(x.shape[:start]), math.prod(x.shape[start:])), dim=1).reshape(x.shape)
    return coerced_2d


_REDUCTIONS: dict[str, Callable[[Tensor, tuple[int, ...], bool], Tensor]] = {
    "ReduceMean": lambda x, d, k: x.mean(dim=d, keepdim=k), "ReduceSum": lambda x, d, k: x.sum(dim=d, keepdim=k),
    "ReduceMax": lambda x, d, k: x.amax(dim=d, keepdim=k), "ReduceMin": lambda x, d, k: x.amin(dim=d, keepdim=k),
}


@_kernel(*_REDUCTIONS)
def _reduce(node: _Node) -> Kernel:
    fn = _REDUCTIONS[node.op]
    keepdims = bool(node.attrs.get("keepdims", 1))
    noop_with_empty_axes = bool(node.attrs.get("noop_with_empty_axes", 0))

    def run(xs: Inputs) -> Tensor:
        x, axes = xs[0], _axes(node, xs, 1)
        if not axes:
            if noop_with_empty_axes:
                return x
            axes = list(range(x.dim()))
        return fn(x, tuple(a % x.dim() for a in axes), keepdims)
    return run


# ---------------------------------------------------------------------------------------------- dense, convolution


@_kernel("MatMul")
def _matmul(node: _Node) -> Kernel:
    return lambda xs: torch.matmul(xs[0], xs[1])


@_kernel("Gemm")
def _gemm(node: _Node) -> Kernel:
    alpha, beta = float(node.attrs.get("alpha", 1.0)), float(node.attrs.get("beta", 1.0))
    trans_a, trans_b = bool(node.attrs.get("transA", 0)), bool(node.attrs.get("transB", 0))

    def run(xs: Inputs) -> Tensor:
        a, b, c = xs[0], xs[1], _given(xs, 2)
        y = (a.t() if trans_a else a) @ (b.t() if trans_b else b)
        y = y if alpha == 1.0 else alpha * y
        if c is not None:
            y = y + (c if beta == 1.0 else beta * c)
        return y
    return run


_AUTO_PADS = ("NOTSET", "VALID", "SAME_UPPER", "SAME_LOWER")


def _window(node: _Node) -> tuple[str, list[int] | None, list[int] | None, list[int] | None]:
    """auto_pad, pads, strides, dilations of a convolution or pooling node (None: the default for the rank)."""
    auto_pad = str(node.attrs.get("auto_pad", "NOTSET"))
    if auto_pad not in _AUTO_PADS:
        raise Refused(f"auto_pad={auto_pad!r} is not one of {_AUTO_PADS}")
    return auto_pad, node.attrs.get("pads"), node.attrs.get("strides"), node.attrs.get("dilations")


def _pads(auto_pad: str, pads: list[int] | None, size: Sequence[int], kernel: Sequence[int], strides: Sequence[int],
          dilations: Sequence[int]) -> tuple[list[int], list[int]]:
    """Padding before and after each spatial dimension; SAME_* pad so that the output is ceil(input / stride)."""
    rank = len(size)
    if auto_pad == "NOTSET":
        pads = list(pads) if pads else [0] * (2 * rank)
        return pads[:rank], pads[rank:]
    if auto_pad == "VALID":
        return [0] * rank, [0] * rank
    begin, end = [], []
    for n, k, s, d in zip(size, kernel, strides, dilations):
        total = max(0, (math.ceil(n / s) - 1) * s + (k - 1) * d + 1 - n)
        small, large = total // 2, total - total // 2
        begin.append(small if auto_pad == "SAME_UPPER" else large)
        end.append(large if auto_pad == "SAME_UPPER" else small)
    return begin, end


def _torch_pad(begin: Sequence[int], end: Sequence[int]) -> list[int]:
    """ONNX's (all begins, all ends) as F.pad's (last dimension's begin, end, then the one before, ...)."""
    return [v for b, e in zip(reversed(begin), reversed(end)) for v in (b, e)]


@_kernel("Conv")
def _conv(node: _Node) -> Kernel:
    auto_pad, pads, strides, dilations = _window(node)
    group = int(node.attrs.get("group", 1))

    def run(xs: Inputs) -> Tensor:
        x, w, b = xs[0], xs[1], _given(xs, 2)
        rank = x.dim() - 2
        if rank not in (1, 2, 3):
            raise Refused(f"Conv over {rank} spatial dimensions is not supported")
        conv = (F.conv1d, F.conv2d, F.conv3d)[rank - 1]
        s, d = strides or [1] * rank, dilations or [1] * rank
        begin, end = _pads(auto_pad, pads, x.shape[2:], w.shape[2:], s, d)
        if begin != end:
            x, begin = F.pad(x, _torch_pad(begin, end)), [0] * rank
        return conv(x, w, b, s, begin, d, group)
    return run


@_kernel("MaxPool", "AveragePool")
def _pool(node: _Node) -> Kernel:
    auto_pad, pads, strides, dilations = _window(node)
    kernel = list(node.attrs["kernel_shape"])
    ceil_mode = bool(node.attrs.get("ceil_mode", 0))
    include_pad = bool(node.attrs.get("count_include_pad", 0))
    if node.op == "MaxPool":
        node.refuse_used_outputs("Indices")
    elif ceil_mode or (dilations and any(d != 1 for d in dilations)):
        raise Refused("AveragePool with ceil_mode or dilations is not supported")
    rank = len(kernel)
    if rank not in (1, 2, 3):
        raise Refused(f"{node.op} over {rank} spatial dimensions is not supported")
    s, d = strides or [1] * rank, dilations or [1] * rank

    def run(xs: Inputs) -> Tensor:
        x = xs[0]
        begin, end = _pads(auto_pad, pads, x.shape[2:], kernel, s, d)
        padded = any(begin) or any(end)
        if node.op == "MaxPool":
            x = F.pad(x, _torch_pad(begin, end), value=-math.inf) if padded else x
            return (F.max_pool1d, F.max_pool2d, F.max_pool3d)[rank - 1](x, kernel, s, 0, d, ceil_mode=ceil_mode)
        pool = (F.avg_pool1d, F.avg_pool2d, F.avg_pool3d)[rank - 1]
        if not padded:
            return pool(x, kernel, s)
        total = pool(F.pad(x, _torch_pad(begin, end)), kernel, s)
        if include_pad:
            return total
        inside = F.pad(torch.ones_like(x[:1, :1]), _torch_pad(begin, end))  # the share of each window in the input
        return total / pool(inside, kernel, s)
    return run


@_kernel("GlobalAveragePool", "GlobalMaxPool")
def _global_pool(node: _Node) -> Kernel:
    if node.op == "GlobalAveragePool":
        return lambda xs: xs[0].mean(dim=tuple(range(2, xs[0].dim())), keepdim=True)
    return lambda xs: xs[0].amax(dim=tuple(range(2, xs[0].dim())), keepdim=True)


@_kernel("BatchNormalization")
def _batch_norm(node: _Node) -> Kernel:
    if node.attrs.get("training_mode", 0):
        raise Refused("training_mode=1 is not supported (inference only)")
    node.refuse_used_outputs("running statistics")
    epsilon = float(node.attrs.get("epsilon", 1e-5))

    def run(xs: Inputs) -> Tensor:
        x, scale, bias, mean, var = xs[:5]
        shape = (1, -1) + (1,) * (x.dim() - 2)
        factor = scale / torch.sqrt(var + epsilon)
        return (x - mean.reshape(shape)) * factor.reshape(shape) + bias.reshape(shape)
    return run


@_kernel("LayerNormalization")
def _layer_norm(node: _Node) -> Kernel:
    node.refuse_used_outputs("Mean or InvStdDev")
    axis, epsilon = int(node.attrs.get("axis", -1)), float(node.attrs.get("epsilon", 1e-5))

    def run(xs: Inputs) -> Tensor:
        x, scale, bias = xs[0], xs[1], _given(xs, 2)
        dims = tuple(range(axis % x.dim(), x.dim()))
        mean = x.mean(dim=dims, keepdim=True)
        var = (x - mean).square().mean(dim=dims, keepdim=True)
        y = (x - mean) / torch.sqrt(var + epsilon) * scale
        return y if bias is None else y + bias
    return run


# ---------------------------------------------------------------------------------------------- shapes


@_kernel("Shape")
def _shape(node: _Node) -> Kernel:
    start, end = node.attrs.get("start", 0), node.attrs.get("end")
    return lambda xs: torch.tensor(list(xs[0].shape)[start:end], dtype=torch.int64, device=xs[0].device)


@_kernel("Size")
def _size(node: _Node) -> Kernel:
    return lambda xs: torch.tensor(xs[0].numel(), dtype=torch.int64, device=xs[0].device)


@_kernel("Reshape")
def _reshape(node: _Node) -> Kernel:
    allow_zero = bool(node.attrs.get("allowzero", 0))

    def run(xs: Inputs) -> Tensor:
        x, shape = xs[0], _ints(xs[1])
        if not allow_zero:  # 0 copies the input's dimension
            shape = [x.shape[i] if s == 0 else s for i, s in enumerate(shape)]
        return x.reshape(shape)
    return run


@_kernel("Flatten")
def _flatten(node: _Node) -> Kernel:
    axis = int(node.attrs.get("axis", 1))

    def run(xs: Inputs) -> Tensor:
        x = xs[0]
        split = axis if axis >= 0 else axis + x.dim()
        return x.reshape(math.prod(x.shape[:split]), math.prod(x.shape[split:]))
    return run


@_kernel("Transpose")
def _transpose(node: _Node) -> Kernel:
    perm = node.attrs.get("perm")
    return lambda xs: xs[0].permute(list(perm) if perm is not None else list(reversed(range(xs[0].dim()))))


@_kernel("Squeeze")
def _squeeze(node: _Node) -> Kernel:
    def run(xs: Inputs) -> Tensor:
        x, axes = xs[0], _axes(node, xs, 1)
        return x.squeeze() if axes is None else x.squeeze(tuple(a % x.dim() for a in axes))
    return run


@_kernel("Unsqueeze")
def _unsqueeze(node: _Node) -> Kernel:
    def run(xs: Inputs) -> Tensor:
        x, axes = xs[0], _axes(node, xs, 1) or []
        rank = x.dim() + len(axes)
        for axis in sorted(a % rank for a in axes):
            x = x.unsqueeze(axis)
        return x
    return run


@_kernel("Concat")
def _concat(node: _Node) -> Kernel:
    axis = int(node.attrs["axis"])
    return lambda xs: torch.cat([x for x in xs if x is not None], dim=axis)


@_kernel("Split")
def _split(node: _Node) -> Kernel:
    axis, parts = int(node.attrs.get("axis", 0)), int(node.attrs.get("num_outputs", len(node.outputs_used)))

    def run(xs: Inputs) -> Sequence[Tensor]:
        x, sizes = xs[0], node.attrs.get("split")
        if sizes is None and _given(xs, 1) is not None:
            sizes = _ints(xs[1])
        if sizes is None:  # equal parts, the last one smaller where the dimension does not divide
            sizes = math.ceil(x.shape[axis] / parts)
        return torch.split(x, sizes if isinstance(sizes, int) else list(sizes), dim=axis)
    return run


@_kernel("Slice")
def _slice(node: _Node) -> Kernel:
    def run(xs: Inputs) -> Tensor:
        x, starts, ends = xs[0], _ints(xs[1]), _ints(xs[2])
        axes = _ints(xs[3]) if _given(xs, 3) is not None else list(range(len(starts)))
        steps = _ints(xs[4]) if _given(xs, 4) is not None else [1] * len(starts)
        for start, end, axis, step in zip(starts, ends, axes, steps):
            axis %= x.dim()
            bounds = slice(start, end, step).indices(x.shape[axis])  # numpy's clamping, which ONNX follows
            if step > 0:
                x = x[(slice(None),) * axis + (slice(*bounds),)]
            else:
                x = x.index_select(axis, torch.arange(*bounds, device=x.device))
        return x
    return run


@_kernel("Gather")
def _gather(node: _Node) -> Kernel:
    axis = int(node.attrs.get("axis", 0))

    def run(xs: Inputs) -> Tensor:
        x, indices = xs[0], xs[1].to(torch.int64)
        a = axis % x.dim()
        indices = torch.where(indices < 0, indices + x.shape[a], indices)
        picked = x.index_select(a, indices.reshape(-1))
        return picked.reshape(x.shape[:a] + indices.shape + x.shape[a + 1:])
    return run


@_kernel("ConstantOfShape")
def _constant_of_shape(node: _Node) -> Kernel:
    value = node.attrs.get("value")
    value = torch.zeros(1) if value is None else value
    fill = value.reshape(-1)[0].item()
    return lambda xs: torch.full(_bounded(_ints(xs[0])), fill, dtype=value.dtype, device=xs[0].device)


@_kernel("Expand")
def _expand(node: _Node) -> Kernel:
    # ONNX broadcasts both ways (a target dimension of 1 keeps the input's), torch's expand only one way.
    return lambda xs: xs[0].expand(_bounded(xs[0].shape, _ints(xs[1])))


@_kernel("Tile")
def _tile(node: _Node) -> Kernel:
    def run(xs: Inputs) -> Tensor:
        repeats = _ints(xs[1])
        _bounded([n * r for n, r in zip(xs[0].shape, repeats)])
        return xs[0].repeat(repeats)
    return run


@_kernel("Pad")
def _pad(node: _Node) -> Kernel:
    mode = str(node.attrs.get("mode", "constant"))
    if mode != "constant":
        raise Refused(f"Pad mode {mode!r} is not supported (only 'constant')")

    def run(xs: Inputs) -> Tensor:
        x, pads, value = xs[0], _ints(xs[1]), _given(xs, 2)
        axes = _ints(xs[3]) if _given(xs, 3) is not None else list(range(x.dim()))
        begin, end = [0] * x.dim(), [0] * x.dim()
        for i, axis in enumerate(axes):
            begin[axis % x.dim()], end[axis % x.dim()] = pads[i], pads[i + len(axes)]
        _bounded([n + b + e for n, b, e in zip(x.shape, begin, end)])
        return F.pad(x, _torch_pad(begin, end), value=0.0 if value is None else value.item())
    return run


@_kernel("Constant")
def _constant(node: _Node) -> Kernel:
    raise AssertionError("Constant nodes become buffers in OnnxModule")  # never called: listed for SUPPORTED_OPS


SUPPORTED_OPS: frozenset[str] = frozenset(_KERNELS)
"""The operators read (the safety list): a graph with any other is refused."""


def _constant_value(attrs: dict[str, object]) -> Tensor:
    if "value" in attrs:
        return attrs["value"]
    if "value_float" in attrs or "value_floats" in attrs:
        return torch.tensor(attrs.get("value_float", attrs.get("value_floats")), dtype=torch.float32)
    if "value_int" in attrs or "value_ints" in attrs:
        return torch.tensor(attrs.get("value_int", attrs.get("value_ints")), dtype=torch.int64)
    raise Refused(f"Constant with {sorted(attrs)} is not supported (tensors, floats and ints only)")


# ---------------------------------------------------------------------------------------------- loading, checking


def _external_tensors(model: onnx.ModelProto) -> list[str]:
    tensors = list(model.graph.initializer)
    tensors += [a.t for n in model.graph.node for a in n.attribute if a.type == onnx.AttributeProto.TENSOR]
    return [t.name or "(unnamed)" for t in tensors if t.data_location == TensorProto.EXTERNAL or t.external_data]


def load_onnx_bytes(data: bytes, *, max_bytes: int) -> onnx.ModelProto:
    """Parse and check an uploaded ONNX file; Refused (naming the problem) for anything else, pickles above all."""
    if not data:
        raise Refused("the file is empty, not an ONNX model")
    if len(data) > max_bytes:
        raise Refused(f"the file has {len(data):,} bytes, more than the limit of {max_bytes:,}")
    if data[0] == 0x80:
        raise Refused("the file is a Python pickle (it starts with a pickle protocol opcode): pickles are never "
                      "loaded; export the model to ONNX")
    if data[:4] == b"PK\x03\x04":
        try:
            names = zipfile.ZipFile(io.BytesIO(data)).namelist()
        except zipfile.BadZipFile:
            names = []
        if any(name.endswith(".pkl") for name in names):
            raise Refused("the file is a zip archive holding a pickle (a torch.save checkpoint?): pickles are never "
                          "loaded; export the model to ONNX")
        raise Refused("the file is a zip archive, not an ONNX model")
    model = onnx.ModelProto()
    try:
        model.ParseFromString(data)
    except (DecodeError, ValueError, RuntimeError) as err:
        raise Refused(f"the file is not an ONNX model (truncated or not a protobuf): {err}") from None
    if not model.HasField("graph"):
        raise Refused("the file is not an ONNX model: it has no graph")
    external = _external_tensors(model)
    if external:
        raise Refused(f"the ONNX model keeps tensors in external data files, which are not read: {external[:5]}")
    try:
        onnx.checker.check_model(model)
    except (onnx.checker.ValidationError, ValueError, RuntimeError) as err:
        raise Refused(f"the ONNX model fails onnx's checker: {str(err).strip().splitlines()[0]}") from None
    return model


def _default_opset(model: onnx.ModelProto) -> int:
    versions = {o.domain: o.version for o in model.opset_import}
    opset = next((versions[d] for d in DEFAULT_DOMAINS if d in versions), None)
    if opset is None:
        raise Refused("the ONNX model imports no default-domain opset")
    if not MIN_OPSET <= opset <= MAX_OPSET:
        raise Refused(f"the ONNX model uses opset {opset}; opsets {MIN_OPSET} to {MAX_OPSET} are supported")
    return opset


def _refuse_unsupported(model: onnx.ModelProto) -> None:
    """One message naming every operator outside SUPPORTED_OPS (and every non-default domain), not only the first."""
    unsupported = sorted({n.op_type if n.domain in DEFAULT_DOMAINS else f"{n.domain}::{n.op_type}"
                          for n in model.graph.node if n.domain not in DEFAULT_DOMAINS or n.op_type not in SUPPORTED_OPS})
    problems = []
    if unsupported:
        problems.append(f"unsupported ONNX operators: {', '.join(unsupported)}")
    if model.functions:
        problems.append(f"model-local functions are not supported: {', '.join(sorted(f.name for f in model.functions))}")
    if model.graph.sparse_initializer:
        problems.append("sparse initializers are not supported")
    external = _external_tensors(model)
    if external:
        problems.append(f"tensors in external data files are not read: {external[:5]}")
    if problems:
        raise Refused("; ".join(problems))


def _shape_of(value: onnx.ValueInfoProto) -> tuple[int | None, ...] | None:
    """A value's declared shape, None for a symbolic or unknown dimension (and for an unknown rank)."""
    tensor_type = value.type.tensor_type
    if not tensor_type.HasField("shape"):
        return None
    return tuple(d.dim_value if d.HasField("dim_value") else None for d in tensor_type.shape.dim)


def _key(name: str, taken: set[str]) -> str:
    """A module attribute name for an ONNX tensor name (which may hold dots, slashes, colons)."""
    key = re.sub(r"[^0-9A-Za-z_]", "_", name) or "tensor"
    while key in taken or hasattr(nn.Module, key):
        key = f"_{key}"
    taken.add(key)
    return key


class OnnxModule(nn.Module):
    """An ONNX graph evaluated with torch ops: ``forward(*inputs)`` returns the graph's outputs in graph order.

    A node that fails on the inputs given (a batch size fixed at export, wrong shapes) raises Refused naming it.
    Floating-point initializers are parameters in ``weights`` (``initializer_names`` maps each key back to its
    ONNX name), the others and ``Constant`` nodes buffers in ``constants``. Inputs are cast to the declared element
    type (a float graph reads integer observations).
    """

    def __init__(self, model: onnx.ModelProto):
        super().__init__()
        self.opset = _default_opset(model)
        _refuse_unsupported(model)
        graph = model.graph
        self._model = onnx.ModelProto()
        self._model.CopyFrom(model)
        self.weights = nn.ParameterDict()
        self.constants = nn.Module()
        self.initializer_names: dict[str, str] = {}
        self._sources: dict[str, tuple[bool, str]] = {}  # ONNX name -> (is a parameter, key)
        taken: set[str] = set()
        for init in graph.initializer:
            self._add_tensor(init.name, _tensor(init), taken)
        initialized = {init.name for init in graph.initializer}
        inputs = [v for v in graph.input if v.name not in initialized]  # IR < 4 lists initializers as inputs too
        self.input_names = [v.name for v in inputs]
        self.input_shapes = [_shape_of(v) for v in inputs]
        self.input_dtypes = [_dtype(v.type.tensor_type.elem_type) for v in inputs]
        self.output_names = [v.name for v in graph.output]
        self.output_shapes = [_shape_of(v) for v in graph.output]
        self._nodes = self._build_nodes(graph, taken)

    def _add_tensor(self, name: str, value: Tensor, taken: set[str], *, trainable: bool = True) -> None:
        key = _key(name, taken)
        if trainable and value.is_floating_point():
            self.weights[key] = nn.Parameter(value)
            self.initializer_names[key] = name
            self._sources[name] = (True, key)
        else:
            self.constants.register_buffer(key, value)
            self._sources[name] = (False, key)

    def _build_nodes(self, graph: onnx.GraphProto, taken: set[str]) -> list[tuple[Kernel, list[str], list[str], str]]:
        used = {name for node in graph.node for name in node.input} | set(self.output_names)
        nodes, problems = [], []
        for index, proto in enumerate(graph.node):
            try:
                attrs = {a.name: _attribute(a) for a in proto.attribute}
                if proto.op_type == "Constant":
                    self._add_tensor(proto.output[0], _constant_value(attrs), taken, trainable=False)
                    continue
                node = _Node(proto.op_type, attrs, self.opset, tuple(bool(o) and o in used for o in proto.output))
                label = f"{proto.op_type} node {proto.name or index!r}"
                nodes.append((_KERNELS[proto.op_type](node), list(proto.input), list(proto.output), label))
            except Refused as err:
                problems.append(f"{proto.op_type} node {proto.name or index!r}: {err}")
        if problems:
            raise Refused("; ".join(problems))
        return nodes

    def _tensor_named(self, name: str) -> Tensor:
        is_parameter, key = self._sources[name]
        return self.weights[key] if is_parameter else getattr(self.constants, key)

    def forward(self, *inputs: Tensor) -> tuple[Tensor, ...]:
        if len(inputs) != len(self.input_names):
            raise Refused(f"the ONNX graph takes {len(self.input_names)} inputs {self.input_names}, got {len(inputs)}")
        env: dict[str, Tensor] = {name: self._tensor_named(name) for name in self._sources}
        for name, value, dtype in zip(self.input_names, inputs, self.input_dtypes):
            value = torch.as_tensor(value)
            env[name] = value if value.dtype == dtype else value.to(dtype)
        for kernel, input_names, output_names, label in self._nodes:
            try:
                result = kernel([env[name] if name else None for name in input_names])
            except Refused as err:
                raise Refused(f"the ONNX graph fails at {label}: {err}") from None
            except (RuntimeError, ValueError, IndexError, TypeError) as err:  # shapes or types the graph got wrong
                raise Refused(f"the ONNX graph fails at {label}: {str(err).splitlines()[0]}") from err
            results = (result,) if isinstance(result, Tensor) else tuple(result)
            for name, value in zip(output_names, results):
                if name:
                    env[name] = value
        return tuple(env[name] for name in self.output_names)

    def to_onnx(self) -> onnx.ModelProto:
        """The original graph with every floating-point initializer replaced by the parameter's current value."""
        model = onnx.ModelProto()
        model.CopyFrom(self._model)
        position = {init.name: i for i, init in enumerate(model.graph.initializer)}
        for key, name in self.initializer_names.items():
            init = model.graph.initializer[position[name]]
            array = self.weights[key].detach().cpu().numpy().astype(helper.tensor_dtype_to_np_dtype(init.data_type))
            init.CopyFrom(numpy_helper.from_array(array, name))
        return model


def convert(model: onnx.ModelProto) -> OnnxModule:
    """A checked ONNX model (``load_onnx_bytes``) as a differentiable torch module; Refused names every op it lacks."""
    return OnnxModule(model)
