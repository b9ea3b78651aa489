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

import torch

from core.errors import Refused
from core.sim.cells import NUM_CELL_CODES, cell_codes, rule_tables
from core.sim.constants import URGENCY_STEPS
from core.sim.layout import Layout, Terrain
from core.sim.state import State, layout_tensors

NUM_CHANNELS = 26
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
OWN_LOC, OTHER_LOC, OWN_ORIENTATION, OTHER_ORIENTATION = 0, 1, 2, 6
FIRST_SHARED_CHANNEL = CHANNEL["pot_loc"]
FIRST_DYNAMIC_CHANNEL = CHANNEL["onions_in_pot"]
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


@lru_cache(maxsize=128)
def _template(layout: Layout, device: str, dtype: torch.dtype) -> torch.Tensor:
    """(1, 1, 26 * cells): the static terrain channels set, every other channel zero."""
    terrain = layout_tensors(layout, device).terrain
    template = torch.zeros(NUM_CHANNELS, layout.num_cells, dtype=dtype, device=device)
    for row, terrain_code in enumerate(STATIC_TERRAIN_CHANNELS, start=FIRST_SHARED_CHANNEL):
        if terrain_code is not None:
            template[row] = terrain == terrain_code
    return template.view(1, 1, -1)


@lru_cache(maxsize=128)
def _player_offsets(layout: Layout, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each chef's four ones go inside a game's (2 * 26 * cells) block, by key ``cell * 4 + direction``.

    Chef 0 is "own" in perspective 0 and "other" in perspective 1; chef 1 the reverse. Returns two (cells * 4, 4)
    int64 tables, one per chef: [location, orientation] offsets in its first perspective, then in its second.
    """
    cells = layout.num_cells
    block = NUM_CHANNELS * cells
    key = torch.arange(cells * 4)
    cell, direction = key // 4, key % 4
    own = torch.stack((OWN_LOC * cells + cell, (OWN_ORIENTATION + direction) * cells + cell), dim=1)
    other = torch.stack((OTHER_LOC * cells + cell, (OTHER_ORIENTATION + direction) * cells + cell), dim=1)
    chef0 = torch.cat((own, other + block), dim=1)
    chef1 = torch.cat((other, own + block), dim=1)
    return chef0.to(device), chef1.to(device)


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
    """
    batch, cells = state.batch_size, layout.num_cells
    device = state.device
    shape = (batch, 2, NUM_CHANNELS, layout.height, layout.width)
    if out is None:
        out = torch.empty(shape, dtype=dtype, device=device)
    elif tuple(out.shape) != shape or not out.is_contiguous():
        raise Refused(f"out must be a contiguous tensor of shape {shape}, got {tuple(out.shape)}")
    elif out.device != device:
        raise Refused(f"out is on {out.device} but the state is on {device}")
    planes = out.view(batch, 2, NUM_CHANNELS, cells)
    # Channels 0-15: the player channels (zero here) and the static terrain, from the template.
    planes[:, :, :FIRST_DYNAMIC_CHANNEL] = _template(layout, str(device), out.dtype).view(
        1, 1, NUM_CHANNELS, cells)[:, :, :FIRST_DYNAMIC_CHANNEL]
    # Channels 16-25 are the same for both chefs and a function of each cell's code (and of the game's urgency):
    # one table lookup (core.sim.cells), written to both perspectives at once.
    values = rule_tables(device).channels.index_select(0, _dynamic_codes(state, horizon=horizon).view(-1))
    planes[:, :, FIRST_DYNAMIC_CHANNEL:] = values.view(batch, 1, cells, -1).transpose(2, 3)

    # Player channels 0-9 (zero from the template): eight ones per game, looked up by each chef's cell * 4 + facing.
    chef0_offsets, chef1_offsets = _player_offsets(layout, str(device))
    key = state.pos * 4 + state.ori
    offsets = torch.cat((chef0_offsets.index_select(0, key[:, 0]), chef1_offsets.index_select(0, key[:, 1])), dim=1)
    out.view(-1).index_fill_(0, (offsets + _game_starts(batch, 2 * NUM_CHANNELS * cells, str(device))).view(-1), 1)
    return out


@lru_cache(maxsize=64)
def _game_starts(batch: int, block: int, device: str) -> torch.Tensor:
    """(batch, 1): where each game's block starts in the flattened observation."""
    return torch.arange(0, batch * block, block, device=device).unsqueeze(1)


def _dynamic_codes(state: State, *, horizon: int) -> torch.Tensor:
    """(B, cells) row of each cell in ``RuleTables.channels``: its cell code, with the held objects placed on their
    chefs' cells (chefs stand on floor, never on counters), plus ``NUM_CELL_CODES`` in games whose urgency is on."""
    grid = state.objects.scatter(1, state.pos, state.held)
    urgent = ((horizon - state.timestep) < URGENCY_STEPS).long().mul_(NUM_CELL_CODES)
    return cell_codes(grid, state.pot_onions, state.pot_tick).add_(urgent.unsqueeze(1))
