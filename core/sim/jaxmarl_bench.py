"""JaxMARL's Overcooked on CPU, XLA-compiled, as ``batlab bench sim``'s reference: env-steps/s at given batches.

Run as a script by an interpreter that has ``jax`` and ``jaxmarl`` (the ``reference`` extra, or a separate venv):
it imports nothing of batlab, so the measuring interpreter needs neither torch nor our pins. Each measurement is
``jit(scan(vmap(step)))`` over ``STEPS_PER_CALL`` steps with random joint actions, both chefs' observations kept in
the scan's carry (so XLA computes and writes them every step), timed after compilation. Two steps are measured:
``step_env`` (the transition and the observations) and ``step`` (the same plus JaxMARL's auto-reset, which also
computes a reset state every step). Prints one JSON object per line.

Usage: python jaxmarl_bench.py LAYOUT SECONDS BATCH [BATCH ...]
"""

from __future__ import annotations

import json
import sys
import time
import warnings

STEPS_PER_CALL = 100
LAYOUTS = {"coordination_ring": "coord_ring", "cramped_room": "cramped_room",
           "asymmetric_advantages": "asymm_advantages", "forced_coordination": "forced_coord",
           "counter_circuit_o_1order": "counter_circuit"}
"""batlab's layout names -> JaxMARL's (the classic five; the paper's reconstructed grids have no JaxMARL twin)."""


def measure(layout: str, batch: int, seconds: float, variant: str) -> dict:
    import jax
    import jax.numpy as jnp
    from jaxmarl.environments.overcooked import Overcooked, overcooked_layouts

    env = Overcooked(layout=overcooked_layouts[LAYOUTS[layout]], max_steps=400)
    step = env.step if variant == "step" else env.step_env

    def body(carry, _):
        key, state, _obs = carry
        key, key_actions, key_step = jax.random.split(key, 3)
        actions = jax.random.randint(key_actions, (2, batch), 0, 6)
        obs, state, _, _, _ = jax.vmap(step)(jax.random.split(key_step, batch), state,
                                             {"agent_0": actions[0], "agent_1": actions[1]})
        return (key, state, jnp.stack([obs["agent_0"], obs["agent_1"]], 1)), None

    run = jax.jit(lambda carry: jax.lax.scan(body, carry, None, length=STEPS_PER_CALL)[0])
    key = jax.random.PRNGKey(0)
    obs, state = jax.vmap(env.reset)(jax.random.split(key, batch))
    carry = (key, state, jnp.stack([obs["agent_0"], obs["agent_1"]], 1))
    started = time.perf_counter()
    carry = jax.block_until_ready(run(carry))
    compile_s = time.perf_counter() - started
    calls, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        carry = jax.block_until_ready(run(carry))
        calls += 1
    elapsed = time.perf_counter() - started
    return {"implementation": f"jaxmarl {variant}", "layout": layout, "batch": batch,
            "steps": calls * STEPS_PER_CALL * batch, "seconds": elapsed, "compile_s": round(compile_s, 2),
            "jax": jax.__version__}


def main(argv: list[str]) -> None:
    layout, seconds, batches = argv[0], float(argv[1]), [int(b) for b in argv[2:]]
    warnings.filterwarnings("ignore")
    for batch in batches:
        for variant in ("step_env", "step"):
            print(json.dumps(measure(layout, batch, seconds, variant)), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
