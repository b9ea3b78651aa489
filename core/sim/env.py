"""Gymnasium front ends of the batched simulator: ``OvercookedVectorEnv`` (a batch of games) and ``OvercookedEnv``.

Both are thin shells around ``core.sim.dynamics.step`` and ``core.sim.encoding.encode``; no game logic lives here.

``OvercookedVectorEnv`` (a ``gymnasium.vector.VectorEnv``)
    * actions: ``(num_envs, 2)`` integers, the ``Action`` of chef 0 and chef 1 of every game
      (``single_action_space`` is ``MultiDiscrete([6, 6])``; ``action_space`` is gymnasium's ``batch_space`` of it,
      an ``int64`` ``Box(0, 5, (num_envs, 2))``, as ``SyncVectorEnv`` would declare);
    * observations: ``(num_envs, 2, 26, H, W)``, both chefs' lossless encodings (``encode``), ``obs_dtype``
      (``uint8`` by default); the ``Box`` bounds are the true per-channel maxima (1, except 3 for the two onion
      count channels and ``COOK_TIME`` for the cook-time channel);
    * reward: the team's sparse reward (both chefs' delivery rewards summed), ``float32`` ``(num_envs,)``;
    * ``info["sparse_reward_by_agent"]`` and ``info["shaped_reward_by_agent"]``: ``float32`` ``(num_envs, 2)``;
    * ``terminated`` is always false; ``truncated[b]`` is true on the step whose new state of game ``b`` has
      ``timestep == horizon``.

    Every game keeps its own clock: start states may have different timesteps (each below the horizon, e.g.
    recorded mid-game states), and each game truncates, and resets, at its own horizon. The clocks are kept on the
    host (``timesteps``), so ``step`` never waits on the device to decide truncation.

    Autoreset (``metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP``, like gymnasium's built-in vector envs),
    game by game: the step that returns ``truncated[b]`` keeps game ``b``'s final state (``env.state`` holds the
    terminal state and the returned observation is its encoding). The *next* ``step`` call ignores game ``b``'s
    actions (they are still validated), resets it to its start state and returns its start observation with zero
    rewards (and zero ``*_reward_by_agent`` infos), ``terminated[b]`` and ``truncated[b]`` false; the other games
    step as usual.

    Start states: ``reset()`` without options uses the standard start state. ``reset(options={"states": [d, ...]})``
    (overcooked_ai ``OvercookedState.to_dict()`` dicts, or ``OvercookedState`` objects, one per game) or
    ``reset(options={"state": State})`` (a batched ``State``) use those states; they are remembered and every later
    autoreset returns to them, until the next ``reset`` call (a plain ``reset()`` goes back to the standard start).
    Invalid options raise ``ValueError`` naming the problem and leave the env (state, start states, RNG) unchanged.

    ``array_backend="numpy"`` returns numpy arrays (zero-copy views of fresh CPU tensors where that is safe);
    ``"torch"`` returns torch tensors on ``device`` (use it for CUDA and for training). With ``copy_obs=True`` the
    observation is a new array every call; with ``copy_obs=False`` it is the env's own buffer (for
    ``"numpy"`` on a non-CPU device, a persistent host buffer), which the next ``step``/``reset`` overwrites.

    The simulator is deterministic: ``seed`` only seeds ``env.np_random`` (gymnasium's convention); nothing in the
    game is random.

``OvercookedEnv`` (a ``gymnasium.Env``)
    One game in self-play: one agent picks both chefs' actions. Action ``MultiDiscrete([6, 6])``, observation
    ``Box`` ``(2, 26, H, W)`` ``uint8`` (numpy), reward the team's sparse reward (a float), info with the two
    ``(2,)`` reward-by-agent arrays, truncated at the horizon. ``reset(options={"state": d})`` starts from an
    overcooked_ai state dict (or an ``OvercookedState``, or a one-game ``State``). It runs on a one-game
    ``OvercookedVectorEnv``; stepping past the horizon without ``reset`` raises ``gymnasium.error.ResetNeeded``.

Importing this module registers ``"batlab/Overcooked-v0"`` with gymnasium (``gymnasium.make`` builds an
``OvercookedEnv``; ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`` an ``OvercookedVectorEnv``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from core.errors import Refused
from core.sim.constants import COOK_TIME, NUM_ACTIONS, NUM_CHEFS, ONIONS_PER_SOUP
from core.sim.dynamics import step as sim_step
from core.sim.encoding import CHANNEL, NUM_CHANNELS, encode
from core.sim.interop import state_from_dicts, state_to_dicts
from core.sim.layout import Layout
from core.sim.layouts import load_layout
from core.sim.render import render_text
from core.sim.state import Device, State, initial_state, validated_state

ENV_ID = "batlab/Overcooked-v0"
ARRAY_BACKENDS = ("numpy", "torch")
RENDER_MODES = ["ansi"]

# ---------------------------------------------------------------------------------------------------- helpers


def _resolve_layout(layout: Layout | str) -> Layout:
    if isinstance(layout, Layout):
        return layout
    if isinstance(layout, str):
        return load_layout(layout)
    raise Refused(f"layout must be a Layout or a layout name, got {type(layout).__name__}")


def _dtypes(obs_dtype: Any) -> tuple[torch.dtype, np.dtype]:
    """The (torch, numpy) pair of an observation dtype given as either kind (or a numpy dtype string)."""
    try:
        if isinstance(obs_dtype, torch.dtype):
            torch_dtype = obs_dtype
            np_dtype = torch.empty(0, dtype=torch_dtype).numpy().dtype
        else:
            np_dtype = np.dtype(obs_dtype)
            torch_dtype = torch.from_numpy(np.empty(0, dtype=np_dtype)).dtype
    except (TypeError, RuntimeError) as exc:
        raise Refused(f"obs_dtype must be a numeric dtype with a numpy equivalent, got {obs_dtype!r}") from exc
    if torch_dtype == torch.bool or torch_dtype.is_complex:
        raise Refused(f"obs_dtype must be an integer or float dtype, got {obs_dtype!r}")
    return torch_dtype, np_dtype


def observation_high(layout: Layout) -> np.ndarray:
    """(2, 26, H, W) ``uint8`` upper bound of every observation entry (channels that are always 0 get 1)."""
    high = np.ones((NUM_CHEFS, NUM_CHANNELS, layout.height, layout.width), dtype=np.uint8)
    high[:, CHANNEL["onions_in_pot"]] = ONIONS_PER_SOUP
    high[:, CHANNEL["onions_in_soup"]] = ONIONS_PER_SOUP
    high[:, CHANNEL["soup_cook_time_remaining"]] = COOK_TIME
    return high


def single_observation_space(layout: Layout, dtype: np.dtype | type = np.uint8) -> spaces.Box:
    """The ``Box`` of one game's observation, ``(2, 26, H, W)``."""
    high = observation_high(layout).astype(dtype)
    return spaces.Box(low=np.zeros_like(high), high=high, dtype=dtype)


def single_action_space() -> spaces.MultiDiscrete:
    return spaces.MultiDiscrete([NUM_ACTIONS] * NUM_CHEFS)


def _check_state(layout: Layout, state: Any, num_envs: int, horizon: int, device: torch.device) -> State:
    """A validated copy of ``state`` on ``device``, every game's timestep below the horizon."""
    if not isinstance(state, State):
        raise Refused(f"options['state'] must be a batched State, got {type(state).__name__}")
    checked = validated_state(layout, state, batch_size=num_envs, device=device)
    _check_timesteps(checked.timestep, horizon)
    return checked


def _check_timesteps(timestep: torch.Tensor, horizon: int) -> None:
    late = [(b, t) for b, t in enumerate(timestep.tolist()) if not 0 <= t < horizon]
    if late:
        game, first = late[0]
        raise Refused(
            f"start timesteps must be in 0..{horizon - 1} (horizon {horizon}), got {first} for game {game}"
            + (f" ({len(late)} games in all)" if len(late) > 1 else "")
        )


def _as_dict(item: Any) -> Any:
    to_dict = getattr(item, "to_dict", None)  # an overcooked_ai OvercookedState
    return to_dict() if callable(to_dict) and not isinstance(item, Mapping) else item


# ---------------------------------------------------------------------------------------------------- vector env


class OvercookedVectorEnv(VectorEnv):
    """``num_envs`` Overcooked games stepped together on ``device``; see the module docstring for the contract."""

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": RENDER_MODES}

    def __init__(
        self,
        layout: Layout | str = "coordination_ring",
        num_envs: int = 1,
        horizon: int = 400,
        device: Device = "cpu",
        *,
        obs_dtype: torch.dtype | np.dtype | str = torch.uint8,
        array_backend: str = "numpy",
        copy_obs: bool = True,
        validate_actions: bool = True,
        render_mode: str | None = None,
    ) -> None:
        """
        Args:
            layout: a ``Layout`` or the name of a built-in layout.
            num_envs: games in the batch.
            horizon: steps per episode; ``truncated`` is set when the timestep reaches it.
            device: torch device the games are simulated on.
            obs_dtype: dtype of the observations (torch or numpy dtype); ``uint8`` is exact.
            array_backend: ``"numpy"`` (numpy arrays) or ``"torch"`` (tensors on ``device``).
            copy_obs: return a fresh observation every call (``True``) or the env's buffer, overwritten by the
                next ``step``/``reset`` (``False``).
            validate_actions: check action values are in 0..5. Shapes and dtypes are always checked; on CUDA the
                value check of a tensor costs a device sync, so training loops may turn it off.
            render_mode: ``None`` or ``"ansi"`` (``render()`` then returns one text picture per game).
        """
        self.layout = _resolve_layout(layout)
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise Refused(f"num_envs must be a positive integer, got {num_envs!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise Refused(f"horizon must be a positive integer, got {horizon!r}")
        if array_backend not in ARRAY_BACKENDS:
            raise Refused(f"array_backend must be one of {ARRAY_BACKENDS}, got {array_backend!r}")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise Refused(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
        self.num_envs = int(num_envs)
        self.horizon = int(horizon)
        self.device = torch.device(device)
        self.array_backend = array_backend
        self.copy_obs = bool(copy_obs)
        self.validate_actions = bool(validate_actions)
        self.render_mode = render_mode
        self.obs_dtype, self._np_obs_dtype = _dtypes(obs_dtype)

        self.single_observation_space = single_observation_space(self.layout, self._np_obs_dtype)
        self.single_action_space = single_action_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._observation_space: spaces.Space | None = None  # built on first use: it holds 4 obs-sized arrays

        shape = (self.num_envs, NUM_CHEFS, NUM_CHANNELS, self.layout.height, self.layout.width)
        self._obs = torch.empty(shape, dtype=self.obs_dtype, device=self.device)
        self._host_obs: np.ndarray | None = None  # persistent host copy for numpy + non-CPU device + no copy
        if array_backend == "numpy" and self.device.type != "cpu" and not self.copy_obs:
            pinned = self.device.type == "cuda"
            self._host_obs = torch.empty(shape, dtype=self.obs_dtype, pin_memory=pinned).numpy()

        self._standard_start = initial_state(self.layout, self.num_envs, device=self.device)
        self._start_state = self._standard_start
        self._start_timesteps = np.zeros(self.num_envs, dtype=np.int64)
        self._state = self._standard_start
        self._timesteps = self._start_timesteps.copy()  # every game's clock, on the host
        self._pending = np.zeros(self.num_envs, dtype=bool)  # games whose next step is their autoreset
        self._needs_reset = True

    # ------------------------------------------------------------------ properties

    @property
    def observation_space(self) -> spaces.Space:
        """The batched observation ``Box`` ``(num_envs, 2, 26, H, W)`` (built lazily: it is large)."""
        if self._observation_space is None:
            self._observation_space = batch_space(self.single_observation_space, self.num_envs)
        return self._observation_space

    @observation_space.setter
    def observation_space(self, space: spaces.Space) -> None:
        self._observation_space = space

    @property
    def state(self) -> State:
        """The current batch of states. The env never modifies it in place (each step makes new tensors);
        do not modify it either."""
        return self._state

    @property
    def timesteps(self) -> np.ndarray:
        """(num_envs,) ``int64``: the timestep each game is at (a copy of the host clocks)."""
        return self._timesteps.copy()

    @property
    def timestep(self) -> int:
        """The timestep every game is at; ``Refused`` when the games' clocks differ (read ``timesteps``)."""
        first = int(self._timesteps[0])
        if (self._timesteps != first).any():
            raise Refused(f"the games are at different timesteps {sorted(set(self._timesteps.tolist()))}; "
                          "read env.timesteps")
        return first

    @property
    def autoreset_pending(self) -> np.ndarray:
        """(num_envs,) bool: the games that truncated on the last step (the next ``step`` resets them)."""
        return self._pending.copy()

    @property
    def uses_custom_start(self) -> bool:
        """Whether resets (and autoresets) go to start states given in ``reset`` options."""
        return self._start_state is not self._standard_start

    def state_dicts(self) -> list[dict[str, Any]]:
        """The current states as overcooked_ai ``OvercookedState.to_dict()`` dicts, one per game."""
        return state_to_dicts(self.layout, self._state)

    # ------------------------------------------------------------------ reset / step

    def _start_from_options(self, options: Mapping[str, Any] | None) -> State:
        if options is None:
            return self._standard_start
        if not isinstance(options, Mapping):
            raise Refused(f"options must be a dict, got {type(options).__name__}")
        unknown = sorted(set(options) - {"state", "states"})
        if unknown:
            raise Refused(f"unknown reset option(s) {unknown}; supported: 'state' (a State), 'states' (dicts)")
        if "state" in options and "states" in options:
            raise Refused("pass either options['state'] (a State) or options['states'] (dicts), not both")
        if "state" in options:
            return _check_state(self.layout, options["state"], self.num_envs, self.horizon, self.device)
        if "states" in options:
            dicts = options["states"]
            if isinstance(dicts, Mapping) or not isinstance(dicts, Sequence) or isinstance(dicts, str):
                raise Refused(
                    f"options['states'] must be a list of {self.num_envs} overcooked_ai state dicts, "
                    f"got {type(dicts).__name__}"
                )
            if len(dicts) != self.num_envs:
                raise Refused(
                    f"options['states'] has {len(dicts)} state dicts but the env has num_envs={self.num_envs}"
                )
            try:
                state = state_from_dicts(self.layout, [_as_dict(d) for d in dicts], device=self.device)
            except ValueError as exc:
                raise Refused(f"options['states']: {exc}") from exc
            except (TypeError, KeyError, AttributeError) as exc:
                raise Refused(f"options['states']: malformed state dict ({type(exc).__name__}: {exc})") from exc
            _check_timesteps(state.timestep, self.horizon)
            return state
        return self._standard_start

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset every game; ``options`` as in the module docstring. Returns ``(obs, {})``."""
        start = self._start_from_options(options)  # validates before anything changes
        super().reset(seed=seed)
        self._start_state = start
        self._start_timesteps = start.timestep.cpu().numpy().astype(np.int64)  # one sync per reset, not per step
        self._restart()
        return self._observation(), {}

    def _restart(self) -> None:
        self._state = self._start_state
        self._timesteps = self._start_timesteps.copy()
        self._needs_reset = False
        self._pending = np.zeros(self.num_envs, dtype=bool)
        encode(self.layout, self._state, horizon=self.horizon, out=self._obs)

    def _actions(self, actions: Any) -> torch.Tensor:
        expected = (self.num_envs, NUM_CHEFS)
        if isinstance(actions, torch.Tensor):
            if tuple(actions.shape) != expected:
                raise Refused(f"actions must have shape {expected} (num_envs, chefs), got {tuple(actions.shape)}")
            if actions.dtype == torch.bool or actions.is_floating_point() or actions.is_complex():
                raise Refused(f"actions must be integers, got dtype {actions.dtype}")
            if self.validate_actions and bool(((actions < 0) | (actions >= NUM_ACTIONS)).any()):
                raise Refused(
                    f"actions must be in 0..{NUM_ACTIONS - 1}, got values {int(actions.min())}..{int(actions.max())}"
                )
            return actions.to(device=self.device, dtype=torch.long)
        try:
            array = np.asarray(actions)
        except ValueError as exc:  # ragged nested lists
            raise Refused(f"actions must be a {expected} integer array: {exc}") from exc
        if array.shape != expected:
            raise Refused(f"actions must have shape {expected} (num_envs, chefs), got {array.shape}")
        if array.dtype.kind not in "iu":
            raise Refused(f"actions must be integers, got dtype {array.dtype}")
        if self.validate_actions and ((array < 0) | (array >= NUM_ACTIONS)).any():
            raise Refused(f"actions must be in 0..{NUM_ACTIONS - 1}, got values {array.min()}..{array.max()}")
        return torch.from_numpy(array.astype(np.int64)).to(self.device)

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Advance every game by one joint action ``(num_envs, 2)``; returns ``(obs, reward, terminated,
        truncated, info)``. The call after a truncation is the autoreset step (actions ignored)."""
        if self._needs_reset:
            raise ResetNeeded("call reset() before step()")
        actions_t = self._actions(actions)
        pending = self._pending
        if pending.all():  # the whole batch truncated together: reset it without stepping
            self._restart()
            sparse = torch.zeros(self.num_envs, NUM_CHEFS, dtype=torch.float32, device=self.device)
            shaped = torch.zeros_like(sparse)
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            state, sparse_i, shaped_i = sim_step(self.layout, self._state, actions_t)
            sparse, shaped = sparse_i.to(torch.float32), shaped_i.to(torch.float32)
            if pending.any():  # the games that truncated last step go back to their start instead
                mask = torch.from_numpy(pending).to(self.device)
                state = State.where(mask, self._start_state, state)
                sparse = sparse.masked_fill(mask[:, None], 0.0)
                shaped = shaped.masked_fill(mask[:, None], 0.0)
            self._state = state
            self._timesteps = np.where(pending, self._start_timesteps, self._timesteps + 1)
            truncated = ~pending & (self._timesteps >= self.horizon)
            self._pending = truncated
            encode(self.layout, self._state, horizon=self.horizon, out=self._obs)
        reward = sparse.sum(1)
        terminated_t = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        truncated_t = torch.from_numpy(truncated).to(self.device)
        info = {"sparse_reward_by_agent": self._out(sparse), "shaped_reward_by_agent": self._out(shaped)}
        return self._observation(), self._out(reward), self._out(terminated_t), self._out(truncated_t), info

    # ------------------------------------------------------------------ output conversion

    def _out(self, tensor: torch.Tensor) -> Any:
        """A freshly computed tensor in the chosen backend (numpy: a zero-copy view on CPU)."""
        if self.array_backend == "torch":
            return tensor
        return tensor.numpy() if tensor.device.type == "cpu" else tensor.cpu().numpy()

    def _observation(self) -> Any:
        obs = self._obs
        if self.array_backend == "torch":
            return obs.clone() if self.copy_obs else obs
        if obs.device.type == "cpu":
            return obs.numpy().copy() if self.copy_obs else obs.numpy()
        if self._host_obs is None:
            return obs.cpu().numpy()
        torch.from_numpy(self._host_obs).copy_(obs)
        return self._host_obs

    # ------------------------------------------------------------------ misc

    def render(self) -> tuple[str, ...] | None:
        """With ``render_mode="ansi"``, one text picture per game; otherwise ``None``."""
        if self.render_mode != "ansi":
            return None
        return tuple(render_text(self.layout, self._state, b) for b in range(self.num_envs))

    def __repr__(self) -> str:
        return (
            f"OvercookedVectorEnv(layout={self.layout.name!r}, num_envs={self.num_envs}, horizon={self.horizon}, "
            f"device={str(self.device)!r}, array_backend={self.array_backend!r})"
        )


# ---------------------------------------------------------------------------------------------------- single env


class OvercookedEnv(gymnasium.Env):
    """One Overcooked game in self-play (one agent controls both chefs); see the module docstring."""

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 4}

    def __init__(self, layout: Layout | str = "coordination_ring", horizon: int = 400, render_mode: str | None = None):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise Refused(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
        self._vec = OvercookedVectorEnv(layout, 1, horizon, "cpu", array_backend="numpy", copy_obs=True)
        self.layout = self._vec.layout
        self.horizon = self._vec.horizon
        self.render_mode = render_mode
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space

    @property
    def state(self) -> State:
        """The current game as a one-game batched ``State`` (read-only)."""
        return self._vec.state

    def state_dict(self) -> dict[str, Any]:
        """The current game as an overcooked_ai state dict."""
        return self._vec.state_dicts()[0]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Reset to the standard start, or to ``options["state"]`` (an overcooked_ai state dict, an
        ``OvercookedState`` or a one-game ``State``)."""
        vec_options = None
        if options is not None:
            if not isinstance(options, Mapping):
                raise Refused(f"options must be a dict, got {type(options).__name__}")
            unknown = sorted(set(options) - {"state"})
            if unknown:
                raise Refused(f"unknown reset option(s) {unknown}; supported: 'state'")
            if "state" in options:
                given = options["state"]
                if isinstance(given, State):
                    vec_options = {"state": given}
                else:
                    given = _as_dict(given)
                    if not isinstance(given, Mapping):
                        raise Refused(
                            f"options['state'] must be an overcooked_ai state dict, got {type(given).__name__}"
                        )
                    vec_options = {"states": [given]}
        obs, _ = self._vec.reset(options=vec_options)  # validates before anything changes
        super().reset(seed=seed)
        return obs[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        try:
            array = np.asarray(action)
        except ValueError as exc:
            raise Refused(f"action must be 2 integers (one per chef): {exc}") from exc
        if array.shape != (NUM_CHEFS,) or array.dtype.kind not in "iu":
            raise Refused(f"action must be 2 integers (one per chef), got {array.dtype} shape {array.shape}")
        if ((array < 0) | (array >= NUM_ACTIONS)).any():
            raise Refused(f"actions must be in 0..{NUM_ACTIONS - 1}, got {array.tolist()}")
        if self._vec._needs_reset:
            raise ResetNeeded("call reset() before step()")
        if self._vec._pending[0]:
            raise ResetNeeded(f"the episode reached the horizon ({self.horizon} steps); call reset()")
        obs, reward, terminated, truncated, info = self._vec.step(array[None])
        info = {key: value[0] for key, value in info.items()}
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        return render_text(self.layout, self._vec.state, 0)


# ---------------------------------------------------------------------------------------------------- registration


def _register() -> None:
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point=f"{__name__}:OvercookedEnv",
        vector_entry_point=f"{__name__}:OvercookedVectorEnv",
        kwargs={"layout": "coordination_ring"},
    )


_register()

__all__ = [
    "ENV_ID",
    "OvercookedEnv",
    "OvercookedVectorEnv",
    "observation_high",
    "single_action_space",
    "single_observation_space",
]
