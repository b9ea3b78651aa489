"""overcooked_ai's 26-channel lossless state encoding, batched, for both chefs.

``encode(layout, state, horizon)`` returns ``(B, 2, 26, H, W)`` with
``obs[b, i, c, y, x] == OvercookedGridworld.lossless_state_encoding(state_b, horizon)[i][x, y, c]``: each chef sees
the game from its own perspective, its own channels first.

| channel | name | value |
|---|---|---|
| 0 | own chef location | 1 at the observing chef's cell |
| 1 | other chef location | 1 at the other chef's cell |
| 2-5 | own chef orientation north, south, east, west | 1 at the observing chef's cell, in its facing channel |
| 6-9 | other chef orientation north, south, east, west | same for the other chef |
| 10 | pot_loc | 1 on pots |
| 11 | counter_loc | 1 on counters |
| 12 | onion_disp_loc | 1 on onion dispensers |
| 13 | tomato_disp_loc | always 0 (no tomatoes) |
| 14 | dish_disp_loc | 1 on dish dispensers |
| 15 | serve_loc | 1 on serving locations |
| 16 | onions_in_pot | onions in an idle (not yet cooking) pot |
| 17 | tomatoes_in_pot | always 0 |
| 18 | onions_in_soup | onions in a cooking or ready pot, and 3 where a finished soup lies or is held |
| 19 | tomatoes_in_soup | always 0 |
| 20 | soup_cook_time_remaining | ``COOK_TIME - tick`` on cooking or ready pots |
| 21 | soup_done | 1 on ready pots and where a finished soup lies or is held |
| 22 | dishes | 1 where a dish lies or is held |
| 23 | onions | 1 where an onion lies or is held |
| 24 | tomatoes | always 0 |
| 25 | urgency | 1 everywhere when ``horizon - timestep < 40`` |
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch

from core.errors import Refused
from core.sim.cells import NUM_CELL_CODES, cell_codes, rule_tables
from core.sim.constants import (
    FIRST_DYNAMIC_CHANNEL,
    FIRST_SHARED_CHANNEL,
    NUM_CHANNELS,
    OTHER_LOC,
    OTHER_ORIENTATION,
    OWN_LOC,
    OWN_ORIENTATION,
    URGENCY_STEPS,
)
from core.sim.layout import Layout, Terrain
from core.sim.state import State, layout_tensors

CHANNEL_NAMES: tuple[str, ...] = (
    "own_loc",
    "other_loc",
    "own_orientation_north",
    "own_orientation_south",
    "own_orientation_east",
    "own_orientation_west",
    "other_orientation_north",
    "other_orientation_south",
    "other_orientation_east",
    "other_orientation_west",
    "pot_loc",
    "counter_loc",
    "onion_disp_loc",
    "tomato_disp_loc",
    "dish_disp_loc",
    "serve_loc",
    "onions_in_pot",
    "tomatoes_in_pot",
    "onions_in_soup",
    "tomatoes_in_soup",
    "soup_cook_time_remaining",
    "soup_done",
    "dishes",
    "onions",
    "tomatoes",
    "urgency",
)
CHANNEL = {name: index for index, name in enumerate(CHANNEL_NAMES)}
assert (CHANNEL["own_loc"], CHANNEL["other_loc"], CHANNEL["own_orientation_north"],
        CHANNEL["other_orientation_north"]) == (OWN_LOC, OTHER_LOC, OWN_ORIENTATION, OTHER_ORIENTATION)
assert (CHANNEL["pot_loc"], CHANNEL["onions_in_pot"]) == (FIRST_SHARED_CHANNEL, FIRST_DYNAMIC_CHANNEL)
# Terrain drawn in channels 10-15 (None: tomato dispensers, which batlab layouts never have).
STATIC_TERRAIN_CHANNELS: tuple[Terrain | None, ...] = (
    Terrain.POT,
    Terrain.COUNTER,
    Terrain.ONION_DISPENSER,
    None,
    Terrain.DISH_DISPENSER,
    Terrain.SERVING,
)
assert len(CHANNEL_NAMES) == NUM_CHANNELS
COMPILED_DTYPES = frozenset({torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64, torch.float32,
                             torch.float64})
"""Observation dtypes the compiled CPU encoder (core.sim.kernels) writes; others (bfloat16, float16: numpy has no
bfloat16) take the torch path, which gives the same values."""


@lru_cache(maxsize=128)
def _template(layout: Layout, device: str, dtype: torch.dtype) -> torch.Tensor:
    """(1, 1, 26 * cells): the static terrain channels set, every other channel zero."""
    terrain = layout_tensors(layout, device).terrain
    template = torch.zeros(NUM_CHANNELS, layout.num_cells, dtype=dtype, device=device)
    for row, terrain_code in enumerate(STATIC_TERRAIN_CHANNELS, start=FIRST_SHARED_CHANNEL):
        if terrain_code is not None:
            template[row] = terrain == terrain_code
    return template.view(1, 1, -1)


class _EncoderTables(NamedTuple):
    static: torch.Tensor
    """(1, 1, 16, cells): channels 0-15 as they are before the chefs are drawn (the template's)."""
    player_offsets: torch.Tensor
    """(2 * cells * 4, 4) int64: where each chef's four ones go inside a game's (2 * 26 * cells) block, at row
    ``chef * cells * 4 + cell * 4 + direction``: [location, orientation] in its own perspective's channels, then in
    the other's. Chef 0 is "own" in perspective 0 and "other" in perspective 1; chef 1 the reverse."""
    chef_rows: torch.Tensor
    """(1, 2): the first row of each chef's part of ``player_offsets``."""
    channels: torch.Tensor
    """(1, 10, 2 * cell codes): ``RuleTables.channels`` transposed, to be gathered along its last axis."""
    arrays: tuple[np.ndarray, np.ndarray] | None
    """On CPU, the compiled encoder's tables: ``blank`` (2, 2 * 26 * cells), both perspectives of a game with no chef
    drawn and nothing on any cell, without and with the urgency; and ``channels`` (10, 2 * cell codes)."""


_ENCODER_TABLES: dict[tuple[Layout, torch.device, torch.dtype], _EncoderTables] = {}


def _encoder_tables(layout: Layout, device: torch.device, dtype: torch.dtype) -> _EncoderTables:
    """The encoder's lookup tables of ``layout`` on ``device`` (built once: one dict lookup per call)."""
    key = (layout, device, dtype)
    tables = _ENCODER_TABLES.get(key)
    if tables is None:
        cells = layout.num_cells
        block = NUM_CHANNELS * cells
        index = torch.arange(cells * 4)
        cell, direction = index // 4, index % 4
        own = torch.stack((OWN_LOC * cells + cell, (OWN_ORIENTATION + direction) * cells + cell), dim=1)
        other = torch.stack((OTHER_LOC * cells + cell, (OTHER_ORIENTATION + direction) * cells + cell), dim=1)
        offsets = torch.cat((torch.cat((own, other + block), dim=1), torch.cat((other, own + block), dim=1)))
        static = _template(layout, str(device), dtype).view(1, 1, NUM_CHANNELS, cells)[:, :, :FIRST_DYNAMIC_CHANNEL]
        channels = rule_tables(device).channels.to(dtype).t().unsqueeze(0).contiguous()
        arrays = None
        if device.type == "cpu" and dtype in COMPILED_DTYPES:
            empty = channels[0, :, [0, NUM_CELL_CODES]].t().repeat_interleave(cells, dim=1)  # (2, 10 * cells)
            game = torch.cat((static.reshape(1, -1).expand(2, -1), empty), dim=1)  # (2, 26 * cells): one perspective
            arrays = (game.repeat(1, 2).contiguous().numpy(), channels[0].numpy())
        tables = _EncoderTables(static, offsets.to(device), torch.tensor([[0, cells * 4]], device=device), channels,
                                arrays)
        _ENCODER_TABLES[key] = tables
    return tables


def encode(
    layout: Layout,
    state: State,
    *,
    horizon: int,
    dtype: torch.dtype = torch.uint8,
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """Both chefs' lossless encodings as a ``(B, 2, 26, H, W)`` tensor.

    Values are small integers (at most ``COOK_TIME``), so the default ``uint8`` is exact and a quarter of the memory
    traffic of ``float32``; networks convert on input. Pass ``out`` (a contiguous ``(B, 2, 26, H, W)`` tensor, e.g.
    a slot of a rollout buffer) to write in place: fresh multi-megabyte buffers cost page faults on every step.
    On CPU (``COMPILED_DTYPES``) one compiled loop writes it (core.sim.kernels), elsewhere ``torch_encode``.
    """
    batch = state.batch_size
    device = state.device
    shape = (batch, 2, NUM_CHANNELS, layout.height, layout.width)
    if out is None:
        out = torch.empty(shape, dtype=dtype, device=device)
    elif tuple(out.shape) != shape or not out.is_contiguous():
        raise Refused(f"out must be a contiguous tensor of shape {shape}, got {tuple(out.shape)}")
    elif out.device != device:
        raise Refused(f"out is on {out.device} but the state is on {device}")
    tables = _encoder_tables(layout, device, out.dtype)
    if tables.arrays is not None:  # CPU: one compiled loop over the games (core.sim.kernels), the same values
        from core.sim import kernels

        kernels.encode(state, horizon, *tables.arrays, out)
        return out
    return torch_encode(state, horizon, tables, out)


def torch_encode(state: State, horizon: int, tables: _EncoderTables, out: torch.Tensor) -> torch.Tensor:
    """``encode`` in torch operations, for any device (the compiled CPU path is checked against it)."""
    batch, cells, device = state.batch_size, tables.static.shape[-1], state.device
    planes = out.view(batch, 2, NUM_CHANNELS, cells)
    # Channels 0-15: the player channels (zero here) and the static terrain.
    planes[:, :, :FIRST_DYNAMIC_CHANNEL] = tables.static
    # Channels 16-25 are the same for both chefs and a function of each cell's code (and of the game's urgency):
    # one gather from the table of core.sim.cells.cell_channels, written to both perspectives at once.
    codes = _dynamic_codes(state, horizon=horizon).unsqueeze(1).expand(batch, NUM_CHANNELS - FIRST_DYNAMIC_CHANNEL, cells)
    dynamic = tables.channels.expand(batch, -1, -1).gather(2, codes)
    planes[:, :, FIRST_DYNAMIC_CHANNEL:] = dynamic.unsqueeze(1)

    # Player channels 0-9: eight ones per game, looked up by each chef's cell * 4 + facing.
    rows = (state.pos * 4 + state.ori).add_(tables.chef_rows)
    offsets = tables.player_offsets.index_select(0, rows.view(-1)).view(batch, -1)
    out.view(-1).index_fill_(0, offsets.add_(_game_starts(batch, 2 * NUM_CHANNELS * cells, device)).view(-1), 1)
    return out


_GAME_STARTS: dict[tuple[int, int, torch.device], torch.Tensor] = {}


def _game_starts(batch: int, block: int, device: torch.device) -> torch.Tensor:
    """(batch, 1): where each game's block starts in the flattened observation."""
    key = (batch, block, device)
    starts = _GAME_STARTS.get(key)
    if starts is None:
        if len(_GAME_STARTS) > 64:
            _GAME_STARTS.clear()
        starts = _GAME_STARTS[key] = torch.arange(0, batch * block, block, device=device).unsqueeze(1)
    return starts


def _dynamic_codes(state: State, *, horizon: int) -> torch.Tensor:
    """(B, cells) row of each cell in ``RuleTables.channels``: its cell code, with the held objects placed on their
    chefs' cells (chefs stand on floor, never on counters), plus ``NUM_CELL_CODES`` in games whose urgency is on."""
    grid = state.objects.scatter(1, state.pos, state.held)
    urgent = ((horizon - state.timestep) < URGENCY_STEPS).long().mul_(NUM_CELL_CODES)
    return cell_codes(grid, state.pot_onions, state.pot_tick).add_(urgent.unsqueeze(1))
