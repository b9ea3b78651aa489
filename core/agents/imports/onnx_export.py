"""batlab's agents out to ONNX, the file every other framework's runtime reads.

``export_actor_critic`` writes the graph itself with ``onnx.helper`` from the known architecture (three
convolutions, flatten, dense layers, leaky ReLU, the two heads), so it needs no exporter package and gives the same
graph on every torch version. ``export_module`` goes through ``torch.onnx.export`` for any other module: its
TorchScript exporter needs nothing beyond torch; the dynamo one (``dynamo=True``) needs ``onnxscript``.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from core.agents.network import LEAKY_RELU_SLOPE, ActorCritic

EXPORT_OPSET = 17
"""Default-domain opset of what we write: read by onnxruntime releases since 1.11 and by our converter."""
BATCH_DIM = "N"


def _write(model: onnx.ModelProto, path: Path) -> None:
    """Write through a temporary file in the same folder: a failed export leaves nothing behind."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(model.SerializeToString())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def actor_critic_to_onnx(model: ActorCritic) -> onnx.ModelProto:
    """The network as an ONNX graph: input ``obs`` (N, C, H, W) float32, outputs ``logits`` (N, A), ``value`` (N,)."""
    config = model.config
    nodes: list[onnx.NodeProto] = []
    initializers: list[TensorProto] = []

    def tensor(name: str, value: torch.Tensor) -> str:
        # The convolution weights are channels-last in memory: contiguous() gives ONNX's row-major layout.
        array = value.detach().cpu().contiguous().to(torch.float32).numpy()
        initializers.append(numpy_helper.from_array(array, name))
        return name

    def leaky_relu(x: str, name: str) -> str:
        nodes.append(helper.make_node("LeakyRelu", [x], [name], alpha=LEAKY_RELU_SLOPE))
        return name

    x = "obs"
    for name in ("conv1", "conv2", "conv3"):
        conv: nn.Conv2d = getattr(model, name)
        nodes.append(helper.make_node(
            "Conv", [x, tensor(f"{name}.weight", conv.weight), tensor(f"{name}.bias", conv.bias)], [name],
            kernel_shape=list(conv.kernel_size), pads=list(conv.padding) * 2, strides=list(conv.stride),
            dilations=list(conv.dilation)))
        x = leaky_relu(name, f"{name}.out")
    nodes.append(helper.make_node("Flatten", [x], ["flat"], axis=1))
    x = "flat"
    for i, layer in enumerate(model.dense):
        gemm = [x, tensor(f"dense.{i}.weight", layer.weight), tensor(f"dense.{i}.bias", layer.bias)]
        nodes.append(helper.make_node("Gemm", gemm, [f"dense.{i}"], transB=1))
        x = leaky_relu(f"dense.{i}", f"dense.{i}.out")
    for head, output in ((model.logits_head, "logits"), (model.value_head, "value_column")):
        prefix = "logits_head" if output == "logits" else "value_head"
        gemm = [x, tensor(f"{prefix}.weight", head.weight), tensor(f"{prefix}.bias", head.bias)]
        nodes.append(helper.make_node("Gemm", gemm, [output], transB=1))
    initializers.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "value_axes"))
    nodes.append(helper.make_node("Squeeze", ["value_column", "value_axes"], ["value"]))
    obs = helper.make_tensor_value_info(
        "obs", TensorProto.FLOAT, [BATCH_DIM, config.in_channels, config.height, config.width])
    outputs = [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [BATCH_DIM, config.num_actions]),
               helper.make_tensor_value_info("value", TensorProto.FLOAT, [BATCH_DIM])]
    graph = helper.make_graph(nodes, "batlab_actor_critic", [obs], outputs, initializer=initializers)
    opsets = [helper.make_opsetid("", EXPORT_OPSET)]
    onnx_model = helper.make_model(graph, opset_imports=opsets, producer_name="batlab",
                                   ir_version=helper.find_min_ir_version_for(opsets))
    helper.set_model_props(onnx_model, {"batlab.network_config": json.dumps(config.to_dict())})
    onnx.checker.check_model(onnx_model)
    return onnx_model


def export_actor_critic(model: ActorCritic, path: Path) -> None:
    """Write ``model`` as an ONNX file (see ``actor_critic_to_onnx``) that onnxruntime and our converter read."""
    _write(actor_critic_to_onnx(model), path)


def export_module(module: nn.Module, example: torch.Tensor, path: Path, *, input_name: str = "obs",
                  output_names: Sequence[str] = ("logits",), opset: int | None = None, dynamo: bool = False) -> None:
    """Any module with one input to ONNX through ``torch.onnx.export``, in eval mode, with a dynamic batch dimension.

    ``dynamo=False`` is torch's TorchScript exporter (deprecated since torch 2.9, needs only torch); ``dynamo=True``
    its torch.export one (needs onnxscript; its example batch must be above 1, or the batch is fixed).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    was_training = module.training
    module.eval()
    try:
        if dynamo:
            torch.onnx.export(module, (example,), tmp, dynamo=True, input_names=[input_name],
                              output_names=list(output_names), opset_version=opset, external_data=False,
                              dynamic_shapes=({0: torch.export.Dim(BATCH_DIM)},), verbose=False)
        else:
            axes = {name: {0: BATCH_DIM} for name in (input_name, *output_names)}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                torch.onnx.export(module, (example,), tmp, dynamo=False, input_names=[input_name],
                                  output_names=list(output_names), opset_version=opset, dynamic_axes=axes)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        module.train(was_training)
