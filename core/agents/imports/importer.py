"""Importing a foreign agent: read the file as data, check it on its layout, store it beside a sidecar.

Every import is checked before anything is written: the layout exists, the name is free, the file is what its
format says (pickles and zip archives such as torch ``.pt`` files are refused: nothing is ever unpickled), the
network reads a (26, H, W) observation of that layout, gives 6 finite action outputs (and a finite value when it
has one) on both chefs' observations of the layout's start state. A refused import names the problem and leaves
nothing behind. Stored agents live under ``core.paths.user_agents_root()`` as ``<layout>/<name>.*`` with a sidecar
recording the source format, the file's SHA-256 and size, the layout, who imported it and when.
"""

from __future__ import annotations

import hashlib
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors

from core.agents.checkpoint import CHECKPOINT_ROOT, agent_paths, fill, save_checkpoint, write_sidecar
from core.agents.imports.imported import MAX_ONNX_BYTES, ImportedNetwork, ObsSpec, build_network
from core.agents.network import ActorCritic, NetworkConfig
from core.agents.policy import LogitsPolicy, Policy
from core.agents.registry import agent_roots
from core.errors import Refused
from core.paths import user_agents_root
from core.sim.constants import NUM_ACTIONS
from core.sim.encoding import NUM_CHANNELS, encode
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.sim.state import initial_state

FORMATS = ("onnx", "safetensors", "python")
NAME = re.compile(r"^[a-z0-9_]+(?:-[a-z0-9_]+)*$")
MAX_SAFETENSORS_BYTES = 64 * 2**20
SUFFIX_FORMATS = {".onnx": "onnx", ".safetensors": "safetensors"}
PICKLE_SUFFIXES = (".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".bin", ".zip", ".joblib", ".npy", ".npz")


@dataclass(frozen=True)
class ImportOptions:
    """How to read a foreign agent (the CLI's and the upload form's options)."""

    format: str | None = None
    """onnx, safetensors or python; by default from the file's suffix."""
    obs_layout: str = "channels-first"
    """ONNX: channels-first (N, 26, H, W) or channels-last (N, H, W, 26)."""
    flatten: bool = False
    """ONNX: the graph reads each observation flattened to (N, 26*H*W), in its obs layout's order."""
    output: str = "logits"
    """ONNX: the policy output is logits, probs or log-probs."""
    value_output: str = "auto"
    """ONNX: which output is the value: auto (the other output when there are two), none, or its name."""
    network: dict[str, int] = field(default_factory=dict)
    """safetensors: NetworkConfig fields (conv_filters, hidden_size, hidden_layers); inferred from the tensors."""


def refuse_pickle(data: bytes, what: str) -> None:
    """Refuse pickles (protocol 2 and later start with 0x80) and zip archives (torch.save's format) by their first
    bytes, with a message saying why; anything else that is not ONNX or safetensors fails their own parsers."""
    if data[:1] == b"\x80":
        raise Refused(f"{what} is a Python pickle: batlab never unpickles user files; export ONNX or safetensors")
    if data[:4] == b"PK\x03\x04":
        raise Refused(f"{what} is a zip archive (a torch.save .pt file?): batlab never unpickles user files; "
                      "export the policy to ONNX (torch.onnx.export) or its weights to safetensors")


def _check_name(layout: Layout, name: str) -> str:
    if not NAME.match(name):
        raise Refused(f"agent name must be lowercase letters, digits, '_' and '-' (e.g. 'my-ppo'), got {name!r}")
    agent_id = f"{layout.name}/{name}"
    for root in agent_roots(CHECKPOINT_ROOT):
        if agent_paths(agent_id, root=root)[1].exists():
            raise Refused(f"an agent {agent_id!r} exists already under {root}: choose another --name")
    return agent_id


def _start_obs(layout: Layout) -> torch.Tensor:
    """Both chefs' observations of the layout's start state, (2, 26, H, W) float."""
    return encode(layout, initial_state(layout), horizon=400).reshape(2, NUM_CHANNELS, layout.height,
                                                                         layout.width).float()


def check_network(model: LogitsPolicy, layout: Layout) -> dict[str, Any]:
    """Refuse a network that cannot play ``layout``: what it outputs on the start state must be 6 finite logits
    per chef (and a finite value). Returns what was checked, for the sidecar."""
    model.check(layout)
    obs = _start_obs(layout)
    with torch.no_grad():
        try:
            logits, value = model(obs) if isinstance(model, torch.nn.Module) else (model.logits(obs), obs.new_zeros(2))
        except Refused:
            raise
        except Exception as error:  # the foreign graph itself failed on our observation
            raise Refused(f"the network fails on a (2, 26, {layout.height}, {layout.width}) observation of "
                          f"{layout.name!r}: {type(error).__name__}: {error}") from error
    if logits.shape != (2, NUM_ACTIONS):
        raise Refused(f"the network gives {tuple(logits.shape)} action outputs for 2 observations; batlab's "
                      f"Overcooked has {NUM_ACTIONS} actions")
    if not torch.isfinite(logits).all() or not torch.isfinite(value).all():
        raise Refused(f"the network's outputs on {layout.name!r}'s start state are not finite (NaN or inf)")
    return {"start_state_logits": [[round(float(x), 6) for x in row] for row in logits]}


def _onnx_outputs(graph: Any, options: ImportOptions) -> tuple[int, int | None]:
    """(policy output, value output) indices of a converted graph, as ``options`` name them."""
    names = list(graph.output_names)
    if options.value_output == "none":
        return 0, None
    if options.value_output != "auto":
        if options.value_output not in names:
            raise Refused(f"no output {options.value_output!r} in the graph; its outputs are {names}")
        value = names.index(options.value_output)
        return (1 if value == 0 else 0), value
    if len(names) == 1:
        return 0, None
    if len(names) == 2:
        shapes = [tuple(s or ()) for s in graph.output_shapes]
        policy = 0 if shapes[0][-1:] == (NUM_ACTIONS,) or shapes[1][-1:] != (NUM_ACTIONS,) else 1
        return policy, 1 - policy
    raise Refused(f"the graph has {len(names)} outputs {names}: say which is the value with --value-output NAME "
                  "(or none); the policy output is then the first other one")


def _check_input(graph: Any, spec: ObsSpec, layout: Layout) -> None:
    if len(graph.input_names) != 1:
        raise Refused(f"the graph has {len(graph.input_names)} inputs {list(graph.input_names)}; a policy reads one "
                      "observation")
    shape = tuple(graph.input_shapes[0] or ())
    expected = spec.input_shape
    if shape and (len(shape) != len(expected) + 1 or any(
            d is not None and d != e for d, e in zip(shape[1:], expected))):
        hint = ("; the layouts differ in size" if len(shape) == len(expected) + 1 and sorted(
            d for d in shape[1:] if d) != sorted(expected) else "; try the other --obs-layout or --flatten")
        raise Refused(f"the graph reads observations of shape {shape} (batch first), but layout {layout.name!r} with "
                      f"--obs-layout {spec.obs_layout}{' --flatten' if spec.flatten else ''} gives (N, "
                      f"{', '.join(map(str, expected))}){hint}")


def _check_probabilities(model: ImportedNetwork, layout: Layout) -> None:
    with torch.no_grad():
        probs = model.graph(model._graph_input(_start_obs(layout)))[model.spec.logits_output].reshape(2, -1)
    if (probs < -1e-6).any() or ((probs.sum(-1) - 1).abs() > 1e-3).any():
        raise Refused(f"--output probs, but the policy output on the start state is not a distribution (row sums "
                      f"{[round(float(s), 4) for s in probs.sum(-1)]}): did you mean --output logits?")


def onnx_network(data: bytes, layout: Layout, options: ImportOptions) -> ImportedNetwork:
    """An ONNX file's bytes as a checked network for ``layout``."""
    spec = ObsSpec(height=layout.height, width=layout.width, obs_layout=options.obs_layout, flatten=options.flatten,
                   output=options.output)
    spec.validate()
    probe = build_network(data, spec)
    _check_input(probe.graph, spec, layout)
    policy, value = _onnx_outputs(probe.graph, options)
    model = ImportedNetwork(probe.graph, ObsSpec(**{**spec.to_dict(), "logits_output": policy,
                                                    "value_output": value}), data)
    if options.output == "probs":
        _check_probabilities(model, layout)
    return model


def infer_network_config(tensors: dict[str, torch.Tensor], layout: Layout, given: dict[str, int]) -> NetworkConfig:
    """The NetworkConfig of safetensors weights of batlab's family (any widths and depths), checked on ``layout``."""
    required = ("conv1.weight", "dense.0.weight", "logits_head.weight", "value_head.weight")
    missing = [k for k in required if k not in tensors]
    if missing:
        raise Refused(f"these safetensors are not batlab's actor-critic family: no {', '.join(missing)} "
                      f"(found {sorted(tensors)[:8]}...)")
    conv = tensors["conv1.weight"].shape
    hidden_layers = sum(1 for k in tensors if re.fullmatch(r"dense\.\d+\.weight", k))
    inferred = {"conv_filters": int(conv[0]), "hidden_size": int(tensors["dense.0.weight"].shape[0]),
                "hidden_layers": hidden_layers, "in_channels": int(conv[1]),
                "num_actions": int(tensors["logits_head.weight"].shape[0])}
    for key, value in given.items():
        if key in inferred and inferred[key] != int(value):
            raise Refused(f"network option {key}={value} does not match the weights ({key}={inferred[key]})")
    if inferred["in_channels"] != NUM_CHANNELS or inferred["num_actions"] != NUM_ACTIONS:
        raise Refused(f"the network reads {inferred['in_channels']} channels and has {inferred['num_actions']} "
                      f"actions; batlab's observations have {NUM_CHANNELS} channels and {NUM_ACTIONS} actions")
    flat = inferred["conv_filters"] * (layout.height - 2) * (layout.width - 2)
    if int(tensors["dense.0.weight"].shape[1]) != flat:
        raise Refused(f"the weights were trained on another grid size: their first dense layer reads "
                      f"{int(tensors['dense.0.weight'].shape[1])} features, layout {layout.name!r} "
                      f"({layout.width}x{layout.height}) gives {flat}")
    return NetworkConfig(height=layout.height, width=layout.width, **inferred)


def safetensors_network(data: bytes, layout: Layout, options: ImportOptions) -> ActorCritic:
    try:
        tensors = load_safetensors(data)
    except (SafetensorError, ValueError, OSError) as error:
        raise Refused(f"not a safetensors file (truncated or another format): {error}") from error
    model = ActorCritic(infer_network_config(tensors, layout, options.network))
    fill(model, tensors, "the safetensors file")
    return model


def _source(data: bytes, fmt: str, filename: str | None) -> dict[str, Any]:
    return {"format": fmt, "filename": filename, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def _metadata(layout: Layout, name: str, made_by: str, source: dict[str, Any], extra: dict[str, Any]):
    return {"layout": layout.name, "name": name, "algorithm": name.replace("-", "_"), "seed": 0, "steps": None,
            "imported": True, "source": source, "made_by": made_by,
            "imported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **extra}


def import_agent(data: bytes | Path, *, layout: str, name: str, options: ImportOptions = ImportOptions(),
                 filename: str | None = None, made_by: str = "cli") -> dict[str, Any]:
    """Check and store a foreign agent file (ONNX or safetensors; its bytes or its path); returns its sidecar with
    its ``id``. Python policies are imported by ``import_python_agent``."""
    if isinstance(data, Path):
        filename = filename or data.name
        data = _read_file(data)
    kitchen = load_layout(layout)
    agent_id = _check_name(kitchen, name)
    fmt = options.format or SUFFIX_FORMATS.get(Path(filename or "").suffix.lower())
    if fmt == "python":
        raise Refused("a Python policy is an entry 'module:callable', not a file: use import_python_agent")
    if fmt not in FORMATS:
        raise Refused(f"say the format (--format {'|'.join(FORMATS)}): cannot tell it from {filename!r}")
    refuse_pickle(data, filename or "the file")
    limit = MAX_ONNX_BYTES if fmt == "onnx" else MAX_SAFETENSORS_BYTES
    if not data:
        raise Refused(f"{filename or 'the file'} is empty")
    if len(data) > limit:
        raise Refused(f"{filename or 'the file'} is {len(data) / 2**20:.1f} MiB; the limit for {fmt} is "
                      f"{limit // 2**20} MiB")
    model = onnx_network(data, kitchen, options) if fmt == "onnx" else safetensors_network(data, kitchen, options)
    checked = check_network(model, kitchen)
    weights, _ = agent_paths(agent_id, root=user_agents_root())
    metadata = _metadata(kitchen, name, made_by, _source(data, fmt, filename), {"checked": checked})
    try:
        sidecar_path = save_checkpoint(weights, model, metadata)
    except BaseException:
        _remove(weights)
        raise
    return {"id": agent_id, **json.loads(sidecar_path.read_text())}


def import_python_agent(entry: str, *, layout: str, name: str, made_by: str = "cli",
                        allow_code: bool = False) -> dict[str, Any]:
    """Check and record a black-box Python policy ``module:callable`` (it is run: only with ``allow_code``)."""
    from core.agents.imports.python_policy import build_python_policy
    from core.agents.rollout import rollout

    kitchen = load_layout(layout)
    _check_name(kitchen, name)
    if not allow_code:
        raise Refused("importing a Python policy runs its code: pass --allow-code (the dashboard never does)")
    policy: Policy = build_python_policy(entry, kitchen)
    if isinstance(policy, LogitsPolicy):
        check_network(policy, kitchen)  # type: ignore[arg-type]
    try:
        rollout(kitchen, policy, initial_state(kitchen), steps=2, horizon=400,
                sample=lambda logits: logits.argmax(-1))
    except Refused:
        raise
    except Exception as error:
        raise Refused(f"the Python policy {entry!r} fails on {kitchen.name!r}: {type(error).__name__}: {error}") \
            from error
    _, sidecar_path = agent_paths(f"{kitchen.name}/{name}", root=user_agents_root())
    sidecar_path.parent.mkdir(parents=True, exist_ok=True)
    sidecar = {"format": "python", "entry": entry, **_metadata(kitchen, name, made_by, {"format": "python",
                                                                                       "entry": entry}, {})}
    write_sidecar(sidecar_path, sidecar)
    return {"id": f"{kitchen.name}/{name}", **sidecar}


def _read_file(path: Path) -> bytes:
    if not path.is_file():
        raise Refused(f"no file {path}")
    if path.suffix.lower() in PICKLE_SUFFIXES:
        raise Refused(f"{path.name}: {path.suffix} files are pickles or archives of pickles; batlab never "
                      "unpickles user files: export the policy to ONNX or its weights to safetensors")
    if path.stat().st_size > max(MAX_ONNX_BYTES, MAX_SAFETENSORS_BYTES):
        raise Refused(f"{path.name} is {path.stat().st_size / 2**20:.1f} MiB; the limit is "
                      f"{max(MAX_ONNX_BYTES, MAX_SAFETENSORS_BYTES) // 2**20} MiB")
    return path.read_bytes()


def _remove(weights: Path) -> None:
    for suffix in (".safetensors", ".json", ".onnx", ".safetensors.tmp", ".json.tmp", ".onnx.tmp"):
        weights.with_name(weights.stem + suffix).unlink(missing_ok=True)
