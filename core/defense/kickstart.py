"""BAT's supervised kick-start: distil the original agent into a student that acts alike on perturbed states.

Data (the paper's defense setup): 20 trajectories x 800 steps of the original agent from the clean start; for each
recorded state s its estimated perturbed counterpart s_hat = s with one perturbed start state's units added where
their cells are free (Assumption 1; ``apply_where_free``), the perturbed start state drawn uniformly per sample from
the perturbed set. Both chefs' observations are samples. The student starts from the original agent (not from
scratch) and minimises L = L_o + beta L_p (``core.defense.losses``) with Adam (lr 1e-3) for 100 epochs; the epoch
with the best validation loss is kept. With ``KickstartConfig.patience`` (batlab's fast recipe,
``core.defense.config.BAT_RECIPES``) it stops once the validation loss has not improved by more than
``min_improvement`` for ``patience`` epochs: the same losses and the same epochs, only fewer of them. The 7:3
train/validation split is by trajectory (14 / 6 of 20), batlab's choice so that validation states are not neighbours
of training states. Batches of 1,024 samples (the paper does not
give a batch size). BAT's job does not record the teacher twice: the games its perturbed set's scoring recorded are
the kick-start's when the games, steps and seed agree (``reusable``).

Speed (the losses are unchanged): the teacher's targets are computed once, with the sparse first convolution
(``ActorCritic.forward``), and the student's forward passes take the sparse first convolution with gradients too
(``sparse_grad``): 1.2x faster per minibatch in float32 on this AMD CPU (docs/results/bat-ablation.md).
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch

from core.agents.checkpoint import fill, read_weights, save_checkpoint
from core.agents.network import ActorCritic, train_forward
from core.attack.trajectories import Trajectories, collect_trajectories
from core.defense.config import KickstartConfig
from core.defense.losses import kickstart_loss
from core.errors import Refused
from core.sim.encoding import NUM_CHANNELS, encode
from core.sim.layout import Layout
from core.sim.perturb import UnitPerturbation, apply_where_free
from core.sim.state import State, initial_state

Progress = Callable[[dict[str, Any]], None]


@dataclass
class KickstartData:
    clean: torch.Tensor  # (M, 26, H, W) uint8, both chefs' observations of the recorded states
    perturbed: torch.Tensor  # (M, 26, H, W) uint8, the same samples with a perturbation added where free
    teacher_logits: torch.Tensor  # (M, 6)
    teacher_values: torch.Tensor | None  # (M,); None when the teacher has no value (an imported policy-only net)
    trajectory: torch.Tensor  # (M,) which trajectory each sample came from


@torch.no_grad()
def _teacher_outputs(teacher: ActorCritic, obs: torch.Tensor, chunk: int = 4096) -> tuple[torch.Tensor, torch.Tensor]:
    logits, values = [], []
    for start in range(0, obs.shape[0], chunk):
        lg, v = teacher(obs[start : start + chunk])
        logits.append(lg.float())
        values.append(v.float())
    return torch.cat(logits), torch.cat(values)


def reusable(trajectories: Trajectories | None, layout: Layout, config: KickstartConfig, seed: int) -> bool:
    """Whether ``trajectories`` are the games the kick-start would record: ``config.trajectories`` x
    ``config.trajectory_steps`` from the clean start with ``seed``.

    The attack's scoring (``score_units``) records its trajectories with the same call the kick-start makes
    (``collect_trajectories``: the evaluation protocol, both chefs played by the agent, actions sampled from a
    generator seeded with ``seed``, nothing drawn from torch's global generator), so with the same agent, games,
    steps, seed and start they are the same games, bit for bit: recording them again would only cost the time.
    """
    if trajectories is None:
        return False
    if (trajectories.games, trajectories.steps, trajectories.seed) != (config.trajectories, config.trajectory_steps,
                                                                      seed):
        return False
    first = trajectories.states.index(slice(0, trajectories.games))  # every game's state at t = 0
    clean = initial_state(layout, trajectories.games)
    return all(torch.equal(getattr(first, f.name), getattr(clean, f.name)) for f in fields(State))


def kickstart_dataset(
    teacher: ActorCritic,
    layout: Layout,
    perturbed_sets: Sequence[Sequence[UnitPerturbation]],
    config: KickstartConfig,
    *,
    seed: int = 0,
    trajectories: Trajectories | None = None,
) -> KickstartData:
    """Record the teacher's trajectories and pair every state with its estimated perturbed counterpart.

    ``trajectories``: the teacher's games recorded already on the CPU (BAT's perturbed set scores the teacher first);
    used instead of recording when they are the same games (``reusable``), recorded here otherwise."""
    if not perturbed_sets:
        raise Refused("the perturbed set is empty: the kick-start needs at least one perturbed start state")
    if not reusable(trajectories, layout, config, seed):
        trajectories = collect_trajectories(teacher, layout, games=config.trajectories,
                                            steps=config.trajectory_steps, seed=seed)
    states = trajectories.states
    rows = states.batch_size
    generator = torch.Generator().manual_seed(seed + 7)
    assignment = torch.randint(len(perturbed_sets), (rows,), generator=generator)
    perturbed = states.clone()
    for index, units in enumerate(perturbed_sets):
        chosen = (assignment == index).nonzero().squeeze(1)
        if chosen.numel():
            part = apply_where_free(layout, states.index(chosen), units)
            for name in ("objects", "pot_onions", "pot_tick"):
                getattr(perturbed, name)[chosen] = getattr(part, name)
    horizon = config.trajectory_steps
    shape = (-1, NUM_CHANNELS, layout.height, layout.width)
    clean_obs = encode(layout, states, horizon=horizon).reshape(shape)
    perturbed_obs = encode(layout, perturbed, horizon=horizon).reshape(shape)
    logits, values = _teacher_outputs(teacher, clean_obs)
    if not teacher.has_value:
        values = None
    trajectory = (torch.arange(rows) % config.trajectories).repeat_interleave(2)  # row t * N + n -> n, two chefs
    return KickstartData(clean_obs, perturbed_obs, logits, values, trajectory)


def _split(data: KickstartData, config: KickstartConfig, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    order = torch.randperm(config.trajectories, generator=torch.Generator().manual_seed(seed + 11))
    n_val = max(1, min(config.trajectories - 1, round(config.validation_fraction * config.trajectories)))
    validation = order[:n_val]
    is_val = torch.isin(data.trajectory, validation)
    return (~is_val).nonzero().squeeze(1), is_val.nonzero().squeeze(1)


def _losses(student: ActorCritic, data: KickstartData, rows: torch.Tensor, config: KickstartConfig, *,
            sparse: bool = True):
    logits, values = train_forward(student, data.clean[rows], sparse=sparse)
    logits_hat, values_hat = train_forward(student, data.perturbed[rows], sparse=sparse)
    if data.teacher_values is None:  # no teacher value to match: both value terms are 0 (and carry no gradient)
        teacher_values = values = values_hat = values.detach()
    else:
        teacher_values = data.teacher_values[rows]
    return kickstart_loss(data.teacher_logits[rows], teacher_values, logits, values, logits_hat,
                          values_hat, temperature=config.temperature, alpha=config.alpha, beta=config.beta)


@torch.no_grad()
def _validation_loss(student: ActorCritic, data: KickstartData, rows: torch.Tensor, config: KickstartConfig):
    totals = torch.zeros(3)
    for start in range(0, rows.numel(), 4096):
        part = rows[start : start + 4096]
        totals += torch.tensor([t.item() for t in _losses(student, data, part, config)]) * part.numel()
    return (totals / rows.numel()).tolist()


def early_stop_epoch(history: Sequence[dict[str, Any]], config: KickstartConfig) -> int | None:
    """The epoch after which ``config.patience`` stops the kick-start, read from its validation losses (``history``:
    epoch 0 first), or None when it runs on. An epoch counts as an improvement when its validation loss is below
    ``(1 - min_improvement)`` times the last counted one."""
    if config.patience is None or not history:
        return None
    reference, last = history[0]["val_loss"], history[0]["epoch"]
    for record in history[1:]:
        if record["val_loss"] < reference * (1 - config.min_improvement):
            reference, last = record["val_loss"], record["epoch"]
        elif record["epoch"] - last >= config.patience:
            return record["epoch"]
    return None


def make_student(teacher: ActorCritic) -> ActorCritic:
    """The kick-start's student: a trainable copy of the teacher (the student starts from the teacher). A teacher
    without a value (an imported policy-only network) gets a fresh critic: PPO's fine-tuning fits it."""
    student = copy.deepcopy(teacher)
    if not teacher.has_value:
        student.attach_critic()
    for p in student.parameters():
        p.requires_grad_(True)
    return student


def kickstart(
    teacher: ActorCritic,
    data: KickstartData,
    config: KickstartConfig,
    *,
    seed: int = 0,
    state_dir: Path | None = None,
    progress: Progress | None = None,
    should_stop: Callable[[], bool] | None = None,
    sparse_first_conv: bool = True,
) -> tuple[ActorCritic | None, dict[str, Any]]:
    """Train the student; returns (the best-validation student, or None when cancelled; a summary).

    With ``state_dir`` the student, the best student and the history are saved after every epoch and a later call
    resumes after the last finished epoch (Adam's moments restart: they are not saved). With ``config.patience``
    it stops early (``early_stop_epoch``). ``sparse_first_conv=False``: the student's first convolution as
    ``nn.Conv2d`` (the kick-start before issue 26; ``batlab bench bat`` times both).
    """
    config.validate()
    student = make_student(teacher).train()
    teacher = teacher.eval()
    train_rows, val_rows = _split(data, config, seed)
    history: list[dict[str, float]] = []
    best_loss, best_state, start_epoch = math.inf, copy.deepcopy(student.state_dict()), 0
    if state_dir is not None and (state_dir / "kickstart_progress.json").exists():
        saved = json.loads((state_dir / "kickstart_progress.json").read_text())
        fill(student, read_weights(state_dir / "kickstart_student.safetensors")[0], state_dir)
        best_state = read_weights(state_dir / "kickstart_best.safetensors")[0]
        history, best_loss, start_epoch = saved["history"], saved["best_loss"], saved["epoch"]
    if not history:
        initial = _validation_loss(student, data, val_rows, config)
        history.append({"epoch": 0, "train_loss": None, "val_loss": initial[0], "val_l_o": initial[1],
                        "val_l_p": initial[2], "seconds": 0.0})
        best_loss = initial[0]
    optimizer = torch.optim.Adam(student.parameters(), lr=config.learning_rate)
    generator = torch.Generator().manual_seed(seed + 13 + start_epoch)
    for epoch in range(start_epoch + 1, config.epochs + 1):
        if early_stop_epoch(history, config) is not None:
            break
        if should_stop is not None and should_stop():
            return None, {"stopped_at_epoch": epoch - 1, "history": history}
        started = time.perf_counter()
        order = train_rows[torch.randperm(train_rows.numel(), generator=generator)]
        total, count = 0.0, 0
        for start in range(0, order.numel(), config.batch_size):
            rows = order[start : start + config.batch_size]
            loss, _, _ = _losses(student, data, rows, config, sparse=sparse_first_conv)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * rows.numel()
            count += rows.numel()
        val = _validation_loss(student, data, val_rows, config)
        record = {"epoch": epoch, "train_loss": total / count, "val_loss": val[0], "val_l_o": val[1],
                  "val_l_p": val[2], "seconds": round(time.perf_counter() - started, 3)}
        history.append(record)
        if val[0] < best_loss:
            best_loss, best_state = val[0], copy.deepcopy(student.state_dict())
        if progress is not None:
            progress({"stage": "kickstart", **record, "best_val_loss": best_loss, "epochs": config.epochs})
        if state_dir is not None:
            state_dir.mkdir(parents=True, exist_ok=True)
            save_checkpoint(state_dir / "kickstart_student.safetensors", student, {"epoch": epoch})
            best = copy.deepcopy(student)
            best.load_state_dict(best_state)
            save_checkpoint(state_dir / "kickstart_best.safetensors", best, {"val_loss": best_loss})
            (state_dir / "kickstart_progress.json").write_text(json.dumps(
                {"epoch": epoch, "best_loss": best_loss, "history": history, "config": asdict(config)}))
    student.load_state_dict(best_state)
    return student.eval(), _summary(history, best_loss, config)


def _summary(history: list[dict[str, Any]], best_loss: float, config: KickstartConfig) -> dict[str, Any]:
    best_epoch = min(history, key=lambda r: r["val_loss"])["epoch"]
    return {"best_epoch": best_epoch, "best_val_loss": best_loss, "initial_val_loss": history[0]["val_loss"],
            "epochs": config.epochs, "epochs_run": history[-1]["epoch"],
            "early_stopped": early_stop_epoch(history, config) is not None, "history": history}


def finished_kickstart(state_dir: Path, config: KickstartConfig,
                       teacher: ActorCritic) -> tuple[ActorCritic, dict[str, Any]] | None:
    """The best student and summary of a kick-start already run to its last epoch in ``state_dir`` (else None),
    so a resumed job does not record the teacher's trajectories again."""
    progress_path = state_dir / "kickstart_progress.json"
    if not progress_path.exists():
        return None
    saved = json.loads(progress_path.read_text())
    if saved["epoch"] < config.epochs and early_stop_epoch(saved["history"], config) is None:
        return None
    best = make_student(teacher)
    fill(best, read_weights(state_dir / "kickstart_best.safetensors")[0], state_dir)
    return best.eval(), _summary(saved["history"], saved["best_loss"], config)


def policy_kl(teacher: ActorCritic, student: ActorCritic, obs: torch.Tensor) -> float:
    """Mean KL(pi_teacher || pi_student) over observations (how far the student moved on clean states)."""
    from core.defense.losses import kl_divergence

    with torch.no_grad():
        t_logits, _ = _teacher_outputs(teacher, obs)
        s_logits, _ = _teacher_outputs(student, obs)
    return float(kl_divergence(t_logits, s_logits).mean())

