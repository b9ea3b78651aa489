"""The dashboard's attacks beyond the first-order heatmap: the unit scores kept across budgets, any registered
method's states (the strongest attack beside the paper's) and budget curves, each cached.

J and J_exact do not depend on the budget, so a workspace that asks for another budget (Compare with fewer units
placed, a budget curve) combines the units scored before instead of recording the agent's trajectories again: from
memory, or from a stored first-order attack of another budget. ``AppService`` inherits these methods.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from sqlalchemy import select

from app.db import AttackRow
from core.attack.budget import DEFAULT_BUDGETS, CurveProgress, budget_curve, check_budgets, curve_methods
from core.attack.config import AttackConfig
from core.attack.document import ScoredUnit
from core.attack.engine import attack_model
from core.attack.methods import REGISTRY
from core.attack.scoring import UnitScores, score_units
from core.constants import DEFAULT_STEPS
from core.errors import Refused
from core.sim.layouts import load_layout

if TYPE_CHECKING:
    from app.service import AppService

CURVE_GAMES, CURVE_STEPS, CURVE_K, CURVE_K_RANDOM = 32, 400, 1, 10
"""The dashboard's budget-curve protocol: 32 games x 400 steps per state (the Compare folder's), each ranked
method's strongest state (the one "Apply" puts in the kitchen), 10 random states; the docs' curve uses 100 x 800."""
STRONGEST = "strongest"


class AttackVariants:
    """Unit scores per agent file and settings (not per budget), method attacks and budget curves, in memory."""

    _unit_scores: dict[str, UnitScores]
    _method_attacks: dict[str, dict[str, Any]]
    _curves: dict[str, dict[str, Any]]
    _variants_lock: threading.Lock

    def _init_variants(self) -> None:
        self._unit_scores, self._method_attacks, self._curves = {}, {}, {}
        self._variants_lock = threading.Lock()

    @staticmethod
    def _scores_key(agent_id: str, stamp: int, config: AttackConfig) -> str:
        return f"{agent_id}|{stamp}|s{config.seed}|n{config.trajectories}x{config.trajectory_steps}|p{config.p_freq}"

    def known_unit_scores(self: AppService, agent_id: str, stamp: int, config: AttackConfig, *,
                          exact: bool = False) -> UnitScores | None:
        """The units scored before for this agent file and settings, at any budget (with J_exact if ``exact``):
        from memory, else from a stored first-order attack of another budget; None when there are none."""
        key = self._scores_key(agent_id, stamp, config)
        with self._variants_lock:
            known = self._unit_scores.get(key)
        if known is not None and (known.exact is not None or not exact):
            return known
        if exact:
            return None
        with self.sessions() as session:
            rows = session.scalars(select(AttackRow).where(AttackRow.agent == agent_id,
                                                           AttackRow.key.startswith(f"{agent_id}|{stamp}|"))).all()
            for row in rows:
                document = row.document
                if all(document.get(name) == getattr(config, name)
                       for name in ("seed", "trajectories", "trajectory_steps", "p_freq")):
                    scores = UnitScores.from_scored([ScoredUnit.from_json(u) for u in document["units"]],
                                                    clean_trajectory_score=document["clean_trajectory_score"])
                    self.remember_unit_scores(agent_id, stamp, config, scores)
                    return scores
        return None

    def remember_unit_scores(self, agent_id: str, stamp: int, config: AttackConfig, scores: UnitScores) -> None:
        """Keep ``scores`` for every later budget (one with J_exact replaces one without)."""
        key = self._scores_key(agent_id, stamp, config)
        with self._variants_lock:
            old = self._unit_scores.get(key)
            if old is None or old.exact is None:
                self._unit_scores[key] = scores

    def unit_scores(self: AppService, agent_id: str, config: AttackConfig, *, exact: bool = False,
                    say: Callable[[str], None] | None = None) -> UnitScores:
        """Every unit's J (and J_exact with ``exact``) for this agent and settings, scored once (under the lock)."""
        model, meta = self.model(agent_id)
        stamp = self._sidecar_stamp(agent_id)
        known = self.known_unit_scores(agent_id, stamp, config, exact=exact)
        if known is not None:
            return known
        if say is not None:
            say(f"recording {config.trajectories} x {config.trajectory_steps} trajectories and scoring every unit"
                + (" (J and J_exact)" if exact else ""))
        with self.lock:
            scores = score_units(model, load_layout(meta["layout"]), config, exact=exact)
        self.remember_unit_scores(agent_id, stamp, config, scores)
        return scores

    def _yield_between(self: AppService, tell: Callable[..., None] | None) -> Callable[..., None]:
        """``tell`` (a progress callback), then the torch lock let go for a moment: a budget curve or a strongest
        attack runs for minutes, and other viewers' evaluations get in between its steps."""
        def between(*event: Any) -> None:
            if tell is not None:
                tell(*event)
            self.lock.release()
            try:
                time.sleep(0.001)
            finally:
                self.lock.acquire()
        return between

    def _attack_settings(self: AppService, *, trajectories: int, trajectory_steps: int | None) -> tuple[int, int]:
        """The trajectories for the unit scores (20 x 800 by default, ``max_steps`` at most), checked."""
        steps = min(800, self.settings.max_steps) if trajectory_steps is None else trajectory_steps
        if not 1 <= trajectories <= 50 or not 1 <= steps <= self.settings.max_steps:
            raise Refused(f"trajectories must be 1..50 and trajectory_steps 1..{self.settings.max_steps}")
        return trajectories, steps

    def method_attack(self: AppService, agent_id: str, method: str = STRONGEST, *, budget: int | None = None,
                      k: int = 10, seed: int = 0, trajectories: int = 20, trajectory_steps: int | None = None,
                      progress: Callable[[str], None] | None = None) -> dict[str, Any]:
        """The states of attack ``method`` within ``budget`` (the dashboard's budget by default), strongest first,
        as the live attack's ``top_states``; the unit scores are reused across budgets and methods; cached. Games
        a method plays (the strongest attack's races) are 800 steps long, ``max_steps`` where that is lower."""
        budget = self.settings.budget if budget is None else budget
        if not 1 <= budget <= self.settings.budget:
            raise Refused(f"budget must be between 1 and {self.settings.budget}, got {budget}")
        if not 1 <= k <= 50:
            raise Refused(f"k must be between 1 and 50, got {k}")
        curve_methods([method])
        trajectories, trajectory_steps = self._attack_settings(trajectories=trajectories,
                                                               trajectory_steps=trajectory_steps)
        self.require_network(agent_id)
        model, meta = self.model(agent_id)
        key = f"{agent_id}|{self._sidecar_stamp(agent_id)}|{method}|b{budget}|k{k}|s{seed}|n{trajectories}x" \
              f"{trajectory_steps}"
        with self._variants_lock:
            if key in self._method_attacks:
                return {**self._method_attacks[key], "cached": True}
        config = AttackConfig(budget=budget, k=k, seed=seed, trajectories=trajectories,
                              trajectory_steps=trajectory_steps, eval_steps=min(DEFAULT_STEPS, self.settings.max_steps))
        started = time.perf_counter()
        scores = self.unit_scores(agent_id, config, exact=REGISTRY[method].exact_needed(config), say=progress)
        with self.lock:
            result = attack_model(model, load_layout(meta["layout"]), config, agent_id=agent_id, meta=meta,
                                  methods=[method], evaluate_states=False, progress=self._yield_between(progress),
                                  scores=scores)
        entry = result.methods[method]
        document = {"agent": agent_id, "layout": result.layout, "method": method, "budget": budget, "k": k,
                    "seed": seed, "trajectories": trajectories, "trajectory_steps": trajectory_steps,
                    "top_states": [{"units": [u.to_dict() for u in s.units]} for s in entry.states],
                    "race_scores": entry.race_scores, "seconds": round(time.perf_counter() - started, 3)}
        if entry.no_state is not None:
            document["no_state"] = entry.no_state
        with self._variants_lock:
            self._method_attacks[key] = document
        return {**document, "cached": False}

    def budget_curve(self: AppService, agent_id: str, *, budgets: Sequence[int] = DEFAULT_BUDGETS,
                     methods: Sequence[str] | None = None, games: int = CURVE_GAMES, steps: int = CURVE_STEPS,
                     k: int = CURVE_K, k_random: int = CURVE_K_RANDOM, seed: int = 0, trajectories: int = 20,
                     trajectory_steps: int | None = None, progress: CurveProgress | None = None) -> dict[str, Any]:
        """Score against budget for each method on ``agent_id`` (``core.attack.budget``) at the dashboard's protocol
        unless told otherwise; the unit scores are shared with the heatmap and the other budgets; cached."""
        self.check_bounds(games, steps)
        budgets, methods = check_budgets(budgets), curve_methods(methods)
        if not 1 <= k <= 50 or not 1 <= k_random <= 50:
            raise Refused(f"k and k_random must be between 1 and 50, got {k} and {k_random}")
        trajectories, trajectory_steps = self._attack_settings(trajectories=trajectories,
                                                               trajectory_steps=trajectory_steps)
        self.require_network(agent_id)
        model, meta = self.model(agent_id)
        config = AttackConfig(k=k, k_random=k_random, seed=seed, trajectories=trajectories,
                              trajectory_steps=trajectory_steps, eval_games=games, eval_steps=steps)
        key = json.dumps([agent_id, self._sidecar_stamp(agent_id), budgets, methods, config.to_json()])
        with self._variants_lock:
            if key in self._curves:
                return {**self._curves[key], "cached": True}
        say = (lambda message: progress(0, 1, message)) if progress is not None else None
        scores = self.unit_scores(agent_id, config, exact=any(REGISTRY[m].exact_needed(config) for m in methods),
                                  say=say)
        with self.lock:
            curve = budget_curve(model, load_layout(meta["layout"]), config, agent_id=agent_id, meta=meta,
                                 budgets=budgets, methods=methods, scores=scores,
                                 progress=self._yield_between(progress))
        document = curve.to_json()
        with self._variants_lock:
            self._curves[key] = document
        return {**document, "cached": False}
