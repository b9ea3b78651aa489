"""The batched game state: a dataclass of tensors with a leading batch dimension, and per-layout lookup tables."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from functools import lru_cache

import torch

from core.errors import Refused
from core.sim.constants import (
    COOK_TIME,
    DIRECTION_DELTAS,
    IDLE_TICK,
    NUM_ACTIONS,
    NUM_CHEFS,
    ONIONS_PER_SOUP,
    Direction,
    Obj,
)
from core.sim.layout import TERRAIN_BY_SYMBOL, Layout, Terrain

Device = torch.device | str
OBJ_DTYPE = torch.int8  # dtype of held, objects, pot_onions and pot_tick


@dataclass
class State:
    """A batch of Overcooked states: tensors whose first dimension is the batch.

    ``pos``, ``ori`` and ``timestep`` are ``int64`` (they index lookup tables); the object and pot fields are
    ``int8`` (``OBJ_DTYPE``) to keep the memory traffic of large batches small.

    Cells are flat indices ``y * width + x``. Soups outside pots (on counters or held) are always finished
    3-onion soups, as old-dynamics play produces; a pot's soup is ``pot_onions > 0`` with its ``pot_tick``.
    """

    pos: torch.Tensor
    """(B, 2) cell of each chef (chef 0 is the grid's ``1``)."""
    ori: torch.Tensor
    """(B, 2) facing ``Direction`` of each chef."""
    held: torch.Tensor
    """(B, 2) ``Obj`` held by each chef."""
    objects: torch.Tensor
    """(B, cells) ``Obj`` lying on each counter cell (always ``EMPTY`` elsewhere)."""
    pot_onions: torch.Tensor
    """(B, cells) onions in the soup of each pot cell; 0 means an empty pot (and is 0 off pots)."""
    pot_tick: torch.Tensor
    """(B, cells) cooking tick of each pot's soup: -1 while idle, ``COOK_TIME`` or more when ready."""
    timestep: torch.Tensor
    """(B,) steps taken since the start of the episode."""

    @property
    def batch_size(self) -> int:
        return int(self.pos.shape[0])

    @property
    def device(self) -> torch.device:
        return self.pos.device

    def clone(self) -> State:
        return State(**{f.name: getattr(self, f.name).clone() for f in fields(self)})

    def to(self, device: Device) -> State:
        return State(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def index(self, idx: int | slice | torch.Tensor | Sequence[int]) -> State:
        """A sub-batch (an int keeps the batch dimension: ``state.index(3).batch_size == 1``)."""
        if isinstance(idx, int):
            idx = slice(idx, idx + 1)
        elif not isinstance(idx, (slice, torch.Tensor)):
            idx = torch.as_tensor(list(idx), dtype=torch.long, device=self.device)
        return State(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    @staticmethod
    def cat(states: Sequence[State]) -> State:
        return State(**{f.name: torch.cat([getattr(s, f.name) for s in states]) for f in fields(State)})

    @staticmethod
    def where(condition: torch.Tensor, if_true: State, if_false: State) -> State:
        """Game by game, ``if_true``'s game where the (B,) boolean ``condition`` holds and ``if_false``'s elsewhere
        (the vector env's per-game autoreset)."""
        out = {}
        for f in fields(State):
            a, b = getattr(if_true, f.name), getattr(if_false, f.name)
            out[f.name] = torch.where(condition.view(-1, *([1] * (a.dim() - 1))), a, b)
        return State(**out)

    def equal(self, other: State) -> bool:
        """Same values and dtypes in every field."""
        return all(
            getattr(self, f.name).dtype == getattr(other, f.name).dtype
            and torch.equal(getattr(self, f.name), getattr(other, f.name))
            for f in fields(self)
        )


@dataclass(frozen=True)
class LayoutTensors:
    """Lookup tables of one layout on one device, shared by the step function and the encoder."""

    terrain: torch.Tensor
    """(cells,) ``Terrain`` code of each cell."""
    facing: torch.Tensor
    """(cells * 4,) the cell in front of a chef on cell ``c`` facing ``d``, at index ``c * 4 + d``."""
    move: torch.Tensor
    """(cells, 6) where each action takes a chef, ignoring the other chef (walls and counters block)."""
    is_counter: torch.Tensor
    is_pot: torch.Tensor
    pot_cells: torch.Tensor
    """(pots,) flat cell index of every pot, so pot-wide rules touch only pot columns."""


@lru_cache(maxsize=64)
def _layout_tensors(layout: Layout, device: str) -> LayoutTensors:
    n, width = layout.num_cells, layout.width
    terrain = [int(TERRAIN_BY_SYMBOL[layout.symbol_at(layout.cell_at(i))]) for i in range(n)]
    facing = [[0] * 4 for _ in range(n)]
    move = [[i] * NUM_ACTIONS for i in range(n)]
    for i in range(n):
        x, y = layout.cell_at(i)
        for d, (dx, dy) in enumerate(DIRECTION_DELTAS):
            nx, ny = x + dx, y + dy
            inside = layout.in_bounds((nx, ny))
            target = ny * width + nx if inside else i
            facing[i][d] = target
            if inside and terrain[target] == Terrain.FLOOR:
                move[i][d] = target
    terrain_t = torch.tensor(terrain, dtype=torch.long)
    return LayoutTensors(
        terrain=terrain_t.to(device),
        facing=torch.tensor(facing, dtype=torch.long).view(-1).to(device),
        move=torch.tensor(move, dtype=torch.long).to(device),
        is_counter=(terrain_t == Terrain.COUNTER).to(device),
        is_pot=(terrain_t == Terrain.POT).to(device),
        pot_cells=torch.tensor([layout.cell_index(c) for c in layout.pots], dtype=torch.long).to(device),
    )


def layout_tensors(layout: Layout, device: Device) -> LayoutTensors:
    """The (cached) lookup tables of ``layout`` on ``device``."""
    return _layout_tensors(layout, str(torch.device(device)))


def initial_state(layout: Layout, batch_size: int = 1, *, device: Device = "cpu") -> State:
    """The layout's start state: its ``start_state`` (from a ``.layout`` file) if it has one, otherwise the standard
    one: chefs on their grid starts facing north, empty hands, counters and pots."""
    if batch_size < 1:
        raise Refused(f"batch_size must be at least 1, got {batch_size}")
    if layout.start_state is not None:
        start = layout.start_state
        return State(**{
            name: torch.tensor(getattr(start, name), dtype=_FIELD_DTYPES[name], device=device).expand(batch_size, -1)
            .clone() for name in ("pos", "ori", "held", "objects", "pot_onions", "pot_tick")
        }, timestep=torch.zeros(batch_size, dtype=torch.long, device=device))
    n = layout.num_cells
    starts = torch.tensor([layout.cell_index(c) for c in layout.start_positions], dtype=torch.long, device=device)
    return State(
        pos=starts.expand(batch_size, 2).clone(),
        ori=torch.full((batch_size, 2), int(Direction.NORTH), dtype=torch.long, device=device),
        held=torch.full((batch_size, 2), int(Obj.EMPTY), dtype=OBJ_DTYPE, device=device),
        objects=torch.zeros(batch_size, n, dtype=OBJ_DTYPE, device=device),
        pot_onions=torch.zeros(batch_size, n, dtype=OBJ_DTYPE, device=device),
        pot_tick=torch.full((batch_size, n), IDLE_TICK, dtype=OBJ_DTYPE, device=device),
        timestep=torch.zeros(batch_size, dtype=torch.long, device=device),
    )


__all__ = ["OBJ_DTYPE", "LayoutTensors", "State", "initial_state", "layout_tensors", "validated_state"]


_FIELD_DTYPES = {
    "pos": torch.long,
    "ori": torch.long,
    "held": OBJ_DTYPE,
    "objects": OBJ_DTYPE,
    "pot_onions": OBJ_DTYPE,
    "pot_tick": OBJ_DTYPE,
    "timestep": torch.long,
}


def validated_state(layout: Layout, state: State, *, batch_size: int | None = None, device: Device | None = None) -> State:
    """A copy of ``state`` in the simulator's dtypes on ``device``, after checking that every game is a legal
    old-dynamics state of ``layout``; ``ValueError`` naming the first bad game and field otherwise."""
    num_envs = state.batch_size if batch_size is None else batch_size
    device = state.device if device is None else torch.device(device)
    cells = layout.num_cells
    shapes = {
        "pos": (num_envs, NUM_CHEFS),
        "ori": (num_envs, NUM_CHEFS),
        "held": (num_envs, NUM_CHEFS),
        "objects": (num_envs, cells),
        "pot_onions": (num_envs, cells),
        "pot_tick": (num_envs, cells),
        "timestep": (num_envs,),
    }
    values: dict[str, torch.Tensor] = {}
    for f in fields(State):
        value = getattr(state, f.name)
        if not isinstance(value, torch.Tensor):
            raise Refused(f"state.{f.name} must be a torch tensor, got {type(value).__name__}")
        if tuple(value.shape) != shapes[f.name]:
            raise Refused(
                f"state.{f.name} must have shape {shapes[f.name]} ({num_envs} games, {cells} cells in layout "
                f"{layout.name!r}), got {tuple(value.shape)}"
            )
        if value.dtype == torch.bool or value.is_floating_point() or value.is_complex():
            raise Refused(f"state.{f.name} must have an integer dtype, got {value.dtype}")
        values[f.name] = value.to(device=device, dtype=torch.long)

    tables = layout_tensors(layout, device)
    pos, ori, held = values["pos"], values["ori"], values["held"]
    objects, onions, tick, timestep = values["objects"], values["pot_onions"], values["pot_tick"], values["timestep"]

    def fail(mask: torch.Tensor, message: str) -> None:
        bad = mask.reshape(num_envs, -1).any(1)
        if bool(bad.any()):
            raise Refused(f"state {int(bad.nonzero()[0, 0])}: {message}")

    fail((pos < 0) | (pos >= cells), f"chef positions must be cells 0..{cells - 1}")
    fail(tables.terrain[pos.clamp(0, cells - 1)] != int(Terrain.FLOOR), "a chef stands on a cell that is not floor")
    fail(pos[:, 0] == pos[:, 1], "both chefs stand on the same cell")
    fail((ori < 0) | (ori > 3), "orientations must be Direction values 0..3")
    fail((held < int(Obj.EMPTY)) | (held > int(Obj.SOUP)), "held objects must be Obj values 0..3")
    fail((objects < int(Obj.EMPTY)) | (objects > int(Obj.SOUP)), "counter objects must be Obj values 0..3")
    fail((objects != int(Obj.EMPTY)) & ~tables.is_counter, "objects lie only on counters")
    fail((onions < 0) | (onions > ONIONS_PER_SOUP), f"pot_onions must be 0..{ONIONS_PER_SOUP}")
    fail((onions != 0) & ~tables.is_pot, "pot_onions must be 0 off pots")
    fail((tick < IDLE_TICK) | (tick > COOK_TIME), f"pot_tick must be {IDLE_TICK}..{COOK_TIME}")
    fail((onions == 0) & (tick != IDLE_TICK), f"pot_tick must be {IDLE_TICK} where there is no soup")
    fail((tick >= 0) & (onions != ONIONS_PER_SOUP), "only 3-onion soups cook (old dynamics)")
    fail(timestep < 0, "timestep must be non-negative")
    return State(**{name: values[name].to(_FIELD_DTYPES[name]).clone() for name in _FIELD_DTYPES})
