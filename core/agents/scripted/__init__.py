"""A scripted Overcooked chef pair: a greedy task planner over a BFS motion planner that plays every batlab layout.

``ScriptedPair(layout, epsilon=..., seed=...).act(state)`` returns the (B, 2) joint actions for a batch of games;
``scripted_rollout`` plays whole games with it. Each game of a batch is planned on its own (a plain Python loop:
this is a baseline and a test oracle, not the hot path), from BFS distance tables built once per layout:

1. **Tasks.** Each chef lists candidate tasks for what it holds: deliver a soup; bring a dish to a cooking or ready
   pot; put an onion into a filling pot; fetch a dish, an onion or a soup lying on a counter; hand an object to
   the other chef over a shared counter when it cannot reach the object's destination itself (forced_coordination);
   store a useless object on a counter to free its hands; wait. A task scores ``tier - cost``, the tier ranking
   how useful it is and the cost being its length in steps. Tasks *claim* resources (the onions a pot still needs,
   the dish a pot needs, an object lying on a counter, a free counter), so the chefs never do one job twice: the
   pair's assignment is the better of the two greedy orders (chef 0 picks first, or chef 1 does).
2. **Motion.** The chef with the more valuable task takes its shortest way (BFS over poses, i.e. cell and
   facing); the other one plans around it in space and time (A* that keeps off the first chef's next cells), or,
   when that costs too much, the first one goes round the second. A chef that waits steps off the other's way,
   and a chef that waits for a while parks off it.
3. **Deadlocks.** A chef that tried to move and stayed put for a few steps takes a random move, and a game whose
   state has not changed for a long while (nothing cooking either) gets a short burst of random actions.

With ``epsilon > 0`` each chef's action is replaced, with that probability, by a uniformly random one. Each batch
slot has its own generator seeded from ``seed`` and the slot, so a game replays identically for a seed whatever
else is in the batch.
"""

from __future__ import annotations

from core.agents.scripted.planner import RolloutReport, ScriptedPair, scripted_rollout

__all__ = ["RolloutReport", "ScriptedPair", "scripted_rollout"]
