"""The batched game state: a dataclass of tensors with a leading batch dimension, and per-layout lookup tables."""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Sequence

import torch

from core.sim.constants import DIRECTION_DELTAS, IDLE_TICK, NUM_ACTIONS, Direction, Obj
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

    def assign(self, mask: torch.Tensor, other: State) -> State:
        """A new state taking ``other`` where the (B,) bool ``mask`` is true, ``self`` elsewhere."""
        out = {}
        for f in fields(self):
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            m = mask.view(-1, *([1] * (mine.dim() - 1)))
            out[f.name] = torch.where(m, theirs, mine)
        return State(**out)

    @staticmethod
    def cat(states: Sequence[State]) -> State:
        return State(**{f.name: torch.cat([getattr(s, f.name) for s in states]) for f in fields(State)})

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
    static_channels: torch.Tensor
    """(6, cells) the terrain channels 10-15 of the lossless encoding."""
    is_counter: torch.Tensor
    is_pot: torch.Tensor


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
    from core.sim.encoding import STATIC_TERRAIN_CHANNELS  # the channel table lives with the encoder

    static = torch.zeros(len(STATIC_TERRAIN_CHANNELS), n, dtype=torch.long)
    for row, terrain_code in enumerate(STATIC_TERRAIN_CHANNELS):
        if terrain_code is not None:
            static[row] = torch.tensor([t == terrain_code for t in terrain], dtype=torch.long)
    terrain_t = torch.tensor(terrain, dtype=torch.long)
    return LayoutTensors(
        terrain=terrain_t.to(device),
        facing=torch.tensor(facing, dtype=torch.long).view(-1).to(device),
        move=torch.tensor(move, dtype=torch.long).to(device),
        static_channels=static.to(device),
        is_counter=(terrain_t == Terrain.COUNTER).to(device),
        is_pot=(terrain_t == Terrain.POT).to(device),
    )


def layout_tensors(layout: Layout, device: Device) -> LayoutTensors:
    """The (cached) lookup tables of ``layout`` on ``device``."""
    return _layout_tensors(layout, str(torch.device(device)))


def initial_state(layout: Layout, batch_size: int = 1, *, device: Device = "cpu") -> State:
    """The standard start state: chefs on their grid starts facing north, empty hands, counters and pots."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be at least 1, got {batch_size}")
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


__all__ = ["OBJ_DTYPE", "LayoutTensors", "State", "initial_state", "layout_tensors"]
