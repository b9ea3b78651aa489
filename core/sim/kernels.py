"""The CPU step and encoder as compiled loops (numba) over the same rule tables as the torch ones.

At the batch sizes rollouts use (32-64 games), a torch step and encode cost their ~80 operator dispatches, not their
arithmetic; one compiled loop over the games does each in one call (docs/performance.md). The rules are not written
again here: every outcome comes from ``core.sim.cells``' tables, and the loops only repeat the order of resolution
of ``core.sim.dynamics`` (interactions chef 0 then chef 1, movement, cooking) and the layout of
``core.sim.encoding``. ``tests/test_sim_kernels.py`` checks both against the torch path on random games.

A kernel never reads out of its tables: it checks every value it uses as an index and returns a nonzero code naming
the first bad one, which the caller turns into ``Refused``.
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np
import torch

from core.errors import Refused
from core.sim.cells import NUM_CELL_CODES, ONION_COUNTS, TICKS, Outcome, rule_tables
from core.sim.constants import (
    COOK_TIME,
    DISH_PICKUP_REWARD,
    FIRST_DYNAMIC_CHANNEL,
    IDLE_TICK,
    NUM_ACTIONS,
    NUM_CHANNELS,
    ONIONS_PER_SOUP,
    OTHER_LOC,
    OTHER_ORIENTATION,
    OWN_LOC,
    OWN_ORIENTATION,
    URGENCY_STEPS,
    Action,
    Obj,
)
from core.sim.layout import Layout
from core.sim.state import OBJ_DTYPE, State, layout_tensors

_INTERACT = int(Action.INTERACT)
_STAY = int(Action.STAY)
_DISH = int(Obj.DISH)
_NUM_OBJ = len(Obj)
# Columns of the outcome table.
_HAND, _CELL, _SPARSE, _SHAPED, _TAKES_DISH, _COUNTER_DISHES, _HAND_DISHES = (
    Outcome._fields.index(name) for name in
    ("hand", "cell", "sparse", "shaped", "takes_dish", "counter_dishes", "hand_dishes"))

# Error codes of the kernels (0: fine).
BAD_POSITION, BAD_ORIENTATION, BAD_ACTION, BAD_HELD, BAD_CELL = 1, 2, 3, 4, 5
ERRORS = {
    BAD_POSITION: "a chef's position is not a cell of the layout",
    BAD_ORIENTATION: "a chef's orientation is not a Direction value 0..3",
    BAD_ACTION: f"actions must be integers in 0..{NUM_ACTIONS - 1} (north, south, east, west, stay, interact)",
    BAD_HELD: "a held object is not an Obj value 0..3",
    BAD_CELL: "a cell's object, onions or cooking tick is out of range",
}


@numba.njit(cache=True, nogil=True, inline="always")
def _code(obj: int, onions: int, tick: int) -> int:
    """``core.sim.cells.cell_code``, or -1 when a part is out of range."""
    if obj < 0 or obj >= _NUM_OBJ or onions < 0 or onions > ONIONS_PER_SOUP or tick < IDLE_TICK or tick > COOK_TIME:
        return -1
    return (obj * ONION_COUNTS + onions) * TICKS + tick - IDLE_TICK


@numba.njit(cache=True, nogil=True)
def step_kernel(facing, terrain, move, pot_cells, outcome, contents, pot_tick_table, pot_counts,
                pos, ori, held, objects, pot_onions, pot_tick, timestep, actions,
                new_pos, new_ori, new_held, new_objects, new_pot_onions, new_pot_tick, new_timestep, sparse, shaped):
    """``core.sim.dynamics.step`` for every game ``b``; writes the ``new_*`` arrays and the rewards, returns 0 or an
    error code (the outputs are then partial)."""
    batch, cells = objects.shape
    targets = np.empty(2, np.int64)
    for b in range(batch):
        new_timestep[b] = timestep[b] + 1
        for i in range(2):
            p, d, a, h = pos[b, i], ori[b, i], actions[b, i], held[b, i]
            if p < 0 or p >= cells:
                return BAD_POSITION
            if d < 0 or d > 3:
                return BAD_ORIENTATION
            if a < 0 or a >= NUM_ACTIONS:
                return BAD_ACTION
            if h < 0 or h >= _NUM_OBJ:
                return BAD_HELD
            targets[i] = facing[p * 4 + d]
        # The pot summary and dish counts of the "useful dish pickup" rule, before anyone interacts.
        counted = 0
        for p in pot_cells:
            code = _code(0, pot_onions[b, p], pot_tick[b, p])
            if code < 0:
                return BAD_CELL
            counted += pot_counts[code]
        counter_dishes = 0
        for c in range(cells):
            new_objects[b, c] = objects[b, c]
            new_pot_onions[b, c] = pot_onions[b, c]
            new_pot_tick[b, c] = pot_tick[b, c]
            if objects[b, c] == _DISH:
                counter_dishes += 1
        hand_dishes = (held[b, 0] == _DISH) + (held[b, 1] == _DISH)

        t0, t1 = targets[0], targets[1]
        rows0 = (terrain[t0] * (actions[b, 0] == _INTERACT) * _NUM_OBJ + held[b, 0]) * NUM_CELL_CODES
        rows1 = (terrain[t1] * (actions[b, 1] == _INTERACT) * _NUM_OBJ + held[b, 1]) * NUM_CELL_CODES
        faced0 = _code(objects[b, t0], pot_onions[b, t0], pot_tick[b, t0])
        faced1 = _code(objects[b, t1], pot_onions[b, t1], pot_tick[b, t1])
        if faced0 < 0 or faced1 < 0:
            return BAD_CELL
        first = rows0 + faced0
        same = t0 == t1
        second = rows1 + (outcome[first, _CELL] if same else faced1)
        useful0 = counter_dishes == 0 and hand_dishes < counted
        useful1 = (counter_dishes + outcome[first, _COUNTER_DISHES] == 0) and (hand_dishes + outcome[first, _HAND_DISHES] < counted)
        sparse[b, 0] = outcome[first, _SPARSE]
        sparse[b, 1] = outcome[second, _SPARSE]
        shaped[b, 0] = outcome[first, _TAKES_DISH] * useful0 * DISH_PICKUP_REWARD + outcome[first, _SHAPED]
        shaped[b, 1] = outcome[second, _TAKES_DISH] * useful1 * DISH_PICKUP_REWARD + outcome[second, _SHAPED]
        # The faced cells as the chefs left them (chef 1's code is the final one where they share a cell).
        left1 = outcome[second, _CELL]
        left0 = left1 if same else outcome[first, _CELL]
        new_objects[b, t0] = contents[left0, 0]
        new_pot_onions[b, t0] = contents[left0, 1]
        new_pot_tick[b, t0] = contents[left0, 2]
        new_objects[b, t1] = contents[left1, 0]
        new_pot_onions[b, t1] = contents[left1, 1]
        new_pot_tick[b, t1] = contents[left1, 2]
        new_held[b, 0] = outcome[first, _HAND]
        new_held[b, 1] = outcome[second, _HAND]

        # Movement with overcooked_ai's collision rule; facing turns even when blocked.
        p0, p1 = pos[b, 0], pos[b, 1]
        m0 = move[p0, actions[b, 0]]
        m1 = move[p1, actions[b, 1]]
        collide = m0 == m1 or (m0 == p1 and m1 == p0)
        new_pos[b, 0] = p0 if collide else m0
        new_pos[b, 1] = p1 if collide else m1
        for i in range(2):
            new_ori[b, i] = actions[b, i] if actions[b, i] < _STAY else ori[b, i]

        # Environment effects: an idle pot with 3 onions begins cooking, then every cooking soup ticks.
        for p in pot_cells:
            new_pot_tick[b, p] = pot_tick_table[(new_pot_onions[b, p]) * TICKS + new_pot_tick[b, p] - IDLE_TICK]
    return 0


@numba.njit(cache=True, nogil=True)
def encode_kernel(blank, channels, pos, ori, held, objects, pot_onions, pot_tick, timestep, horizon, out):
    """``core.sim.encoding.encode`` into ``out`` (B, 2 * 26 * cells), each game's two perspectives one after the
    other; ``blank`` (2, 2 * 26 * cells) is a game with no chef drawn and nothing on any cell, without and with the
    urgency, and ``channels`` (10, 2 * cell codes) the dynamic channels of every code. Returns 0 or an error code."""
    batch, cells = objects.shape
    first, block = FIRST_DYNAMIC_CHANNEL * cells, NUM_CHANNELS * cells
    for b in range(batch):
        p0, p1, h0, h1, d0, d1 = pos[b, 0], pos[b, 1], held[b, 0], held[b, 1], ori[b, 0], ori[b, 1]
        if p0 < 0 or p0 >= cells or p1 < 0 or p1 >= cells:
            return BAD_POSITION
        if d0 < 0 or d0 > 3 or d1 < 0 or d1 > 3:
            return BAD_ORIENTATION
        urgent = 1 if horizon - timestep[b] < URGENCY_STEPS else 0
        game, template = out[b], blank[urgent]
        for i in range(2 * block):
            game[i] = template[i]
        # Channels 16-25 of the cells that hold something (counters, pots, the chefs' hands), in both perspectives.
        for c in range(cells):
            obj = h0 if c == p0 else h1 if c == p1 else objects[b, c]
            onions, tick = pot_onions[b, c], pot_tick[b, c]
            if obj == 0 and onions == 0 and tick == IDLE_TICK:
                continue
            code = _code(obj, onions, tick)
            if code < 0:
                return BAD_HELD if c == p0 or c == p1 else BAD_CELL
            code += urgent * NUM_CELL_CODES
            for j in range(NUM_CHANNELS - FIRST_DYNAMIC_CHANNEL):
                value, at = channels[j, code], first + j * cells + c
                game[at] = value
                game[block + at] = value
        # Chef 0 is "own" in the first perspective and "other" in the second; chef 1 the reverse.
        game[OWN_LOC * cells + p0] = 1
        game[(OWN_ORIENTATION + d0) * cells + p0] = 1
        game[OTHER_LOC * cells + p1] = 1
        game[(OTHER_ORIENTATION + d1) * cells + p1] = 1
        game[block + OWN_LOC * cells + p1] = 1
        game[block + (OWN_ORIENTATION + d1) * cells + p1] = 1
        game[block + OTHER_LOC * cells + p0] = 1
        game[block + (OTHER_ORIENTATION + d0) * cells + p0] = 1
    return 0


@lru_cache(maxsize=64)
def _step_tables(layout: Layout) -> tuple[np.ndarray, ...]:
    """The step kernel's tables of ``layout``: numpy views of the torch path's own CPU tables."""
    tables, rules = layout_tensors(layout, "cpu"), rule_tables(torch.device("cpu"))
    return (tables.facing.numpy(), tables.terrain.numpy(), tables.move.numpy(), tables.pot_cells.numpy(),
            rules.outcome.numpy(), rules.contents.numpy(), rules.pot_tick.numpy(), rules.pot_counts.numpy())


def _check(code: int) -> None:
    if code:
        raise Refused(ERRORS[code])


def _field(tensor: torch.Tensor, dtype: torch.dtype) -> np.ndarray:
    """A contiguous numpy view of a tensor in the kernels' dtype (a copy only when it is not one already)."""
    if tensor.dtype != dtype or not tensor.is_contiguous():
        tensor = tensor.to(dtype).contiguous()
    return tensor.numpy()


_DTYPES = (torch.long, torch.long, OBJ_DTYPE, OBJ_DTYPE, OBJ_DTYPE, OBJ_DTYPE, torch.long)


def _arrays(state: State) -> tuple[np.ndarray, ...]:
    """The numpy views of ``state``'s fields (pos, ori, held, objects, pot_onions, pot_tick, timestep).

    A state the kernel made keeps the arrays it was made from, with its tensors, under ``_arrays``; they are used
    only while every field is still that same tensor (a field reassigned since is converted again; one changed in
    place shares its memory with its array). At 64 games this halves a step's cost outside the kernel."""
    fields = (state.pos, state.ori, state.held, state.objects, state.pot_onions, state.pot_tick, state.timestep)
    kept = state.__dict__.get("_arrays")
    if kept is not None and all(a is b for a, b in zip(kept[0], fields, strict=True)):
        return kept[1]
    return tuple(_field(t, dtype) for t, dtype in zip(fields, _DTYPES, strict=True))


def step(layout: Layout, state: State, actions: torch.Tensor) -> tuple[State, torch.Tensor, torch.Tensor]:
    """``core.sim.dynamics.step`` of a CPU batch in one compiled call (same results, bit for bit)."""
    batch, cells = state.batch_size, layout.num_cells
    # The outputs are numpy arrays shared with their tensors (cheaper than torch.empty and .numpy() at small batches).
    pos, ori, sparse, shaped = (np.empty((batch, 2), np.int64) for _ in range(4))
    held = np.empty((batch, 2), np.int8)
    objects, onions, ticks = (np.empty((batch, cells), np.int8) for _ in range(3))
    timestep = np.empty(batch, np.int64)
    _check(step_kernel(*_step_tables(layout), *_arrays(state), _field(actions, torch.long),
                       pos, ori, held, objects, onions, ticks, timestep, sparse, shaped))
    tensor = torch.from_numpy
    new = State(pos=tensor(pos), ori=tensor(ori), held=tensor(held), objects=tensor(objects),
                pot_onions=tensor(onions), pot_tick=tensor(ticks), timestep=tensor(timestep))
    new.__dict__["_arrays"] = ((new.pos, new.ori, new.held, new.objects, new.pot_onions, new.pot_tick, new.timestep),
                               (pos, ori, held, objects, onions, ticks, timestep))
    return new, tensor(sparse), tensor(shaped)


def encode(state: State, horizon: int, blank: np.ndarray, channels: np.ndarray, out: torch.Tensor) -> None:
    """``core.sim.encoding.encode`` of a CPU batch into ``out`` in one compiled call (same values, bit for bit), from
    the encoder's own tables as numpy arrays (``encode_kernel``)."""
    _check(encode_kernel(blank, channels, *_arrays(state), int(horizon), out.view(state.batch_size, -1).numpy()))
