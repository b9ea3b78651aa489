"""The scripted pair's task layer: candidate tasks per held object, resource claims and the pair's assignment."""

from __future__ import annotations

from collections.abc import Hashable, Iterator
from typing import NamedTuple

from core.agents.scripted.geometry import DISH, EMPTY, INF, NUM_DIRECTIONS, ONION, SOUP, Geometry
from core.agents.scripted.records import Game, Memory, Task
from core.sim.constants import COOK_TIME, NUM_CHEFS, ONIONS_PER_SOUP

# Task tiers: a task scores tier - cost (cost in steps), so any task of a higher tier beats a lower one while costs
# stay below the gaps (they do: the largest built-in layout has paths of about 20 steps).
TIER_DELIVER = 1000  # hold a soup: serve it
TIER_DISH_TO_POT = 900  # hold a dish: take the soup of a cooking or ready pot
TIER_COUNTER_SOUP = 850  # a finished soup lies on a counter: pick it up (then serve it)
TIER_ONION_TO_POT = 800  # hold an onion: put it into a filling pot
TIER_FETCH_DISH_URGENT = 750  # a pot will be ready by the time a dish arrives
TIER_FETCH_ONION = 700  # a pot is filling: fetch an onion for it
TIER_FETCH_DISH = 600  # a pot has a soup on the way, but not soon
TIER_MAKE_ROOM = 500  # the partner's hands and counters are all full: clear a shared counter (rare, so it ranks high)
TIER_DISH_FOR_FILLING = 450  # hold a dish for a pot that is still filling: wait by it
TIER_FUTURE_ONION = 400  # every pot is busy: fetch the onion the next soup will need
TIER_DISH_FOR_SOLE_FILLER = 300  # fetch a dish for a filling pot that only this chef can fill (it may store it)
TIER_WAIT = 200  # hold an object nobody needs now: wait by where it will be needed
TIER_IDLE = 0  # nothing useful: stay out of the way
STORE_PENALTY = 300  # a store-then-do task ranks this far below doing it with free hands, so stores only unjam
HANDOVER_PENALTY = 2  # a hand-over is a detour for both chefs: prefer a direct route at equal cost
ONION_FILL_BONUS = 4  # per onion already in a pot: finish the fullest pot first, so soups start cooking sooner
HYSTERESIS_BONUS = 1  # keep last step's task at near-equal scores, so chefs do not flip between two plans
ETA_WEIGHT = 0.5  # how much a dish task is penalised per step it would wait for the pot after arriving

# Timing estimates.
DISH_URGENCY_SLACK = 2  # a dish fetch is urgent when the pot is ready no later than this many steps after arrival
FILL_STEP_ESTIMATE = 8  # rough steps to bring one more onion to a filling pot (for its time-to-ready estimate)
SOUP_TAKE_ESTIMATE = 2  # steps after a pot is ready before a dish-holder has emptied it
STORE_CHOICES = 2  # free counters considered for storing a held object

# (cell, steps to interact with it, the claim it takes: a counter object's, or None for a dispenser)
Source = tuple[int, int, Hashable | None]


class Fetch(NamedTuple):
    """One way to bring an object from a source to a pot."""

    source: int
    claim: Hashable | None  # the source's claim (None: a dispenser)
    pot: int
    onions: int  # in the pot now
    tick: int  # of the pot now
    cost: int  # steps until the object reaches the pot (below INF)
    direct: bool  # this chef carries it to the pot itself (else it hands it over)


def idle_task() -> Task:
    """A fresh idle task (tasks are mutated by the hysteresis bonus, so none may be shared)."""
    return Task(TIER_IDLE, "idle", -1, interact=False, waiting=True)


class Tasks:
    """Each chef's candidate tasks and the pair's assignment (see the package docstring, step 1)."""

    def __init__(self, geo: Geometry) -> None:
        self.geo = geo

    def assign(self, game: Game, memory: Memory) -> list[Task]:
        """The pair's tasks: the better of the two greedy orders over both chefs' candidate lists."""
        capacity = self._capacities(game)
        candidates = [self._candidates(game, chef) for chef in range(NUM_CHEFS)]
        for chef in range(NUM_CHEFS):
            for task in candidates[chef]:
                if task.key == memory.last_key[chef]:
                    task.score += HYSTERESIS_BONUS
            candidates[chef].sort(key=lambda t: -t.score)
        best: list[Task] | None = None
        best_total = -float("inf")
        for order in ((0, 1), (1, 0)):
            left = dict(capacity)
            chosen: list[Task] = [idle_task(), idle_task()]
            for chef in order:
                for task in candidates[chef]:
                    if all(left.get(c, 0) > 0 for c in task.claims):
                        for c in task.claims:
                            left[c] -= 1
                        chosen[chef] = task
                        break
            total = chosen[0].score + chosen[1].score
            if total > best_total:
                best, best_total = chosen, total
        assert best is not None
        return best

    def _capacities(self, game: Game) -> dict[Hashable, int]:
        """How many chefs may claim each resource this step."""
        cap: dict[Hashable, int] = {}
        onions_needed = dishes_needed = future_onions = 0
        for p, (n, tick) in game.pots.items():
            if tick < 0 and n < ONIONS_PER_SOUP:
                cap[("onion", p)] = ONIONS_PER_SOUP - n
                onions_needed += ONIONS_PER_SOUP - n
            else:
                future_onions += ONIONS_PER_SOUP  # the soup after this one
            if n > 0 or tick >= 0:
                cap[("dish", p)] = 1
                dishes_needed += 1
        lying = list(game.counter_objects.values())
        onions_lying, dishes_lying = lying.count(ONION), lying.count(DISH)
        for k in self.geo.counters:
            cap[("counter", k) if k in game.counter_objects else ("free", k)] = 1
        cap["onion_total"] = onions_needed
        # A dispenser fetch is only worth it when the onions already lying on counters do not cover the need.
        cap["onion_disp"] = max(0, onions_needed - onions_lying)
        cap["future"] = future_onions
        cap["future_disp"] = max(0, future_onions - max(0, onions_lying - onions_needed))
        cap["dish_total"] = dishes_needed
        cap["dish_disp"] = max(0, dishes_needed - dishes_lying)
        cap["dish_waiting"] = 1
        return cap

    def _candidates(self, game: Game, chef: int) -> list[Task]:
        held = game.held[chef]
        if held == SOUP:
            tasks = self._soup_tasks(game, chef)
        elif held == DISH:
            tasks = self._dish_tasks(game, chef)
        elif held == ONION:
            tasks = self._onion_tasks(game, chef)
        else:
            tasks = self._empty_tasks(game, chef, extra=0)
        tasks.append(idle_task())
        return tasks

    # Distances ---------------------------------------------------------

    def _pose(self, game: Game, chef: int) -> int:
        return game.pos[chef] * NUM_DIRECTIONS + game.ori[chef]

    def _region(self, game: Game, chef: int) -> int:
        return self.geo.region[game.pos[chef]]

    def _reach(self, game: Game, chef: int, target: int) -> int:
        """Steps for ``chef`` to interact with ``target`` (INF when it cannot)."""
        d = self.geo.dist_to[target][self._pose(game, chef)]
        return d + 1 if d < INF else INF

    def _hop(self, region: int, source: int, target: int) -> int:
        """Steps from interacting with ``source`` to interacting with ``target`` in ``region``."""
        d = self.geo.between[region][source][target]
        return d + 1 if d < INF else INF

    def _handover(self, game: Game, chef: int, start: int, destinations: list[int], obj: int) -> tuple[int, int]:
        """Best shared counter to leave ``obj`` on for the other chef, who takes it to one of ``destinations``.

        ``start`` is where the chef is coming from (-1: its current pose). Returns ``(counter, cost)`` with the
        cost counted to the object's arrival, or ``(-1, INF)`` when no counter serves.
        """
        geo = self.geo
        mine, theirs = self._region(game, chef), self._region(game, 1 - chef)
        if mine == theirs:
            return -1, INF
        shared = [k for k in geo.counters if {mine, theirs} <= geo.target_regions[k]]
        free = [k for k in shared if k not in game.counter_objects]
        if not free or self._partner_needs_shared(game, chef):
            return -1, INF
        # Keep the last free shared counter for the other kind of object unless one of those already waits
        # there: a counter row full of onions would otherwise stop every dish, and the game, for good.
        lying = {game.counter_objects[k] for k in shared if k in game.counter_objects}
        others_waiting = any(o != obj for o in lying)
        if len(free) < 2 and not others_waiting and obj != SOUP:
            return -1, INF
        best, best_cost = -1, INF
        for k in free:
            to_k = self._reach(game, chef, k) if start < 0 else self._hop(mine, start, k)
            onward = min((self._hop(theirs, k, t) for t in destinations), default=INF)
            if to_k < INF and onward < INF and to_k + onward < best_cost:
                best, best_cost = k, to_k + onward
        return best, best_cost

    def _partner_needs_shared(self, game: Game, chef: int) -> bool:
        """Whether the other chef, working apart, holds something and has no free counter of its own: then the
        shared counters are its only way to free its hands, and this chef must not take the last free one. When
        both chefs are in that spot, the one that reaches a pot (it finishes the soups) goes first, else chef 0."""
        other = 1 - chef
        if not self._cornered(game, other):
            return False
        both = {self._region(game, chef), self._region(game, other)}
        free_shared = [
            k for k in self.geo.counters if both <= self.geo.target_regions[k] and k not in game.counter_objects
        ]
        if len(free_shared) > 1:
            return False
        if not self._cornered(game, chef):
            return True
        reaches_pot = [any(self._region(game, c) in self.geo.target_regions[p] for p in game.pots) for c in (0, 1)]
        if reaches_pot[chef] != reaches_pot[other]:
            return reaches_pot[other]
        return other == 0

    def _cornered(self, game: Game, chef: int) -> bool:
        """The chef works apart, holds something and every counter only it reaches is taken."""
        geo = self.geo
        mine, theirs = self._region(game, chef), self._region(game, 1 - chef)
        if mine == theirs or game.held[chef] == EMPTY:
            return False
        own = [k for k in geo.counters if mine in geo.target_regions[k] and theirs not in geo.target_regions[k]]
        return all(k in game.counter_objects for k in own)

    def _partner_fills(self, game: Game, chef: int, pot: int) -> bool:
        """Whether the other chef can put onions into ``pot`` (else only ``chef`` can finish filling it)."""
        return self._region(game, 1 - chef) in self.geo.target_regions[pot]

    @staticmethod
    def _eta(n: int, tick: int) -> int:
        """Steps until a pot's soup is ready (a rough guess while it still fills)."""
        if tick >= COOK_TIME:
            return 0
        if tick >= 0:
            return COOK_TIME - tick
        return COOK_TIME + (ONIONS_PER_SOUP - n) * FILL_STEP_ESTIMATE

    # Per held object ---------------------------------------------------

    def _soup_tasks(self, game: Game, chef: int) -> list[Task]:
        tasks = []
        for s in self.geo.serving:
            d = self._reach(game, chef, s)
            if d < INF:
                tasks.append(Task(TIER_DELIVER - d, "deliver", s))
        if not tasks:
            k, cost = self._handover(game, chef, -1, self.geo.serving, SOUP)
            if k >= 0:
                tasks.append(Task(TIER_DELIVER - cost - HANDOVER_PENALTY, "hand_soup", k, (("free", k),)))
        return tasks

    def _pots_in_reach(self, game: Game, chef: int) -> list[tuple[int, int, int, int]]:
        """(pot, onions, tick, steps to interact with it) of every pot ``chef`` reaches."""
        out = []
        for p, (n, tick) in game.pots.items():
            d = self._reach(game, chef, p)
            if d < INF:
                out.append((p, n, tick, d))
        return out

    def _dish_tasks(self, game: Game, chef: int) -> list[Task]:
        tasks = []
        pots = self._pots_in_reach(game, chef)
        for p, n, tick, d in pots:
            if n == 0 and tick < 0:
                tasks.append(Task(TIER_WAIT - d, "dish_wait", p, waiting=True, ready_in=self._eta(n, tick)))
                continue
            eta = self._eta(n, tick)
            cooking = tick >= 0 or n >= ONIONS_PER_SOUP
            if cooking:
                tier = TIER_DISH_TO_POT
            elif self._partner_fills(game, chef, p):
                tier = TIER_DISH_FOR_FILLING
            else:
                # Nobody else can fill this pot: holding the dish would stop the soup it waits for.
                tier = TIER_WAIT
            claims: tuple[Hashable, ...] = (("dish", p), "dish_total")
            if not cooking:
                # Only one chef may stand by a filling pot with a dish: two would leave nobody to fill the pots.
                claims += ("dish_waiting",)
            tasks.append(Task(tier - max(d, eta) - d / 10, "dish_pot", p, claims, waiting=eta > d, ready_in=eta))
        if not pots:
            k, cost = self._handover(game, chef, -1, list(game.pots), DISH)
            if k >= 0:
                tasks.append(
                    Task(TIER_DISH_TO_POT - cost - HANDOVER_PENALTY, "hand_dish", k, ("dish_total", ("free", k)))
                )
        tasks += self._store_tasks(game, chef)
        return tasks

    def _onion_tasks(self, game: Game, chef: int) -> list[Task]:
        tasks = []
        pots = self._pots_in_reach(game, chef)
        for p, n, tick, d in pots:
            if tick < 0 and n < ONIONS_PER_SOUP:
                score = TIER_ONION_TO_POT - d + n * ONION_FILL_BONUS
                tasks.append(Task(score, "onion_pot", p, (("onion", p), "onion_total")))
            else:
                ready = self._eta(n, tick) + SOUP_TAKE_ESTIMATE
                tasks.append(Task(TIER_WAIT - d, "onion_wait", p, ("future",), waiting=True, ready_in=ready))
        if not pots:
            k, cost = self._handover(game, chef, -1, list(game.pots), ONION)
            if k >= 0:
                score = TIER_ONION_TO_POT - cost - HANDOVER_PENALTY
                tasks.append(Task(score, "hand_onion", k, ("onion_total", ("free", k))))
                tasks.append(Task(TIER_WAIT - cost, "hand_onion_later", k, ("future", ("free", k))))
        tasks += self._store_tasks(game, chef)
        return tasks

    def _store_tasks(self, game: Game, chef: int) -> list[Task]:
        """Put the held object on the nearest free counter, then do an empty-handed task (claims included)."""
        geo = self.geo
        mine, theirs = self._region(game, chef), self._region(game, 1 - chef)
        keep_shared_free = self._partner_needs_shared(game, chef)
        spots = []
        for k in geo.counters:
            if k in game.counter_objects:
                continue
            d = self._reach(game, chef, k)
            # Shared counters carry hand-overs: keep them free when the chefs work apart.
            if mine != theirs and theirs in geo.target_regions[k]:
                if keep_shared_free:
                    continue
                d += FILL_STEP_ESTIMATE
            if d < INF:
                spots.append((d, k))
        # Only tasks that need what the chef does not hold: storing a dish to fetch a dish helps nobody.
        wanted = {
            DISH: ("fetch_onion", "hand_fetch_onion", "counter_soup", "make_room"),
            ONION: ("fetch_dish", "hand_fetch_dish", "counter_soup", "make_room"),
        }.get(game.held[chef], ())
        tasks = []
        # Two spots, so that when both chefs want to store, the one that loses the nearest still has one.
        for d, k in sorted(spots)[:STORE_CHOICES]:
            then = self._empty_tasks(game, chef, extra=d)
            tasks += [
                Task(t.score - STORE_PENALTY, "store", k, t.claims + (("free", k),)) for t in then if t.kind in wanted
            ]
        return tasks

    def _empty_tasks(self, game: Game, chef: int, *, extra: int) -> list[Task]:
        """Tasks for free hands; ``extra`` steps are added to every cost (used by store-then-do tasks)."""
        return (
            self._counter_soup_tasks(game, chef, extra)
            + self._make_room_tasks(game, chef, extra)
            + self._fetch_dish_tasks(game, chef, extra)
            + self._fetch_onion_tasks(game, chef, extra)
        )

    def _sources(self, game: Game, chef: int, dispensers: list[int], obj: int, extra: int) -> list[Source]:
        """(cell, steps to interact with it, claim) of every place to get ``obj``."""
        out: list[Source] = []
        for s in dispensers:
            d = self._reach(game, chef, s)
            if d < INF:
                out.append((s, d + extra, None))
        for k, o in game.counter_objects.items():
            if o == obj:
                d = self._reach(game, chef, k)
                if d < INF:
                    out.append((k, d + extra, ("counter", k)))
        return out

    def _partner_takes(self, game: Game, chef: int, claim: Hashable | None) -> bool:
        """Whether the source is a counter object the partner can take itself: picking it up only to hand it over
        again would undo the hand-over."""
        region, partner_region = self._region(game, chef), self._region(game, 1 - chef)
        return claim is not None and partner_region != region and partner_region in self.geo.target_regions[claim[1]]

    def _partner_fetches(self, game: Game, chef: int, dispensers: list[int]) -> bool:
        """Whether the partner reaches a dispenser itself: then hand-overs only slow both chefs down."""
        partner_region = self._region(game, 1 - chef)
        return any(partner_region in self.geo.target_regions[s] for s in dispensers)

    def _counter_soup_tasks(self, game: Game, chef: int, extra: int) -> list[Task]:
        """Pick up a finished soup lying on a counter (when this chef can serve it)."""
        geo = self.geo
        region = self._region(game, chef)
        tasks: list[Task] = []
        if not any(geo.dist_to[s][self._pose(game, chef)] < INF for s in geo.serving):
            return tasks
        for k, o in game.counter_objects.items():
            if o == SOUP:
                d = self._reach(game, chef, k)
                if d < INF:
                    onward = min(self._hop(region, k, s) for s in geo.serving)
                    tasks.append(Task(TIER_COUNTER_SOUP - d - extra - onward, "counter_soup", k, (("counter", k),)))
        return tasks

    def _make_room_tasks(self, game: Game, chef: int, extra: int) -> list[Task]:
        """The partner holds something and every counter it reaches is taken, so it can neither free its hands nor
        pass anything on: take an onion or a dish off a counter both chefs reach to make room for it."""
        geo = self.geo
        region, partner = self._region(game, chef), 1 - chef
        partner_region = self._region(game, partner)
        tasks: list[Task] = []
        if game.held[partner] == EMPTY or partner_region == region:
            return tasks
        partner_pose = self._pose(game, partner)
        if not all(k in game.counter_objects or geo.dist_to[k][partner_pose] >= INF for k in geo.counters):
            return tasks
        for k, o in game.counter_objects.items():
            if o != SOUP and {region, partner_region} <= geo.target_regions[k]:
                d = self._reach(game, chef, k)
                if d < INF:
                    tasks.append(Task(TIER_MAKE_ROOM - d - extra, "make_room", k, (("counter", k),)))
        return tasks

    def _fetches(self, game: Game, chef: int, dispensers: list[int], obj: int, extra: int) -> Iterator[Fetch]:
        """Every way for ``chef`` to bring ``obj`` to a pot, directly or by a hand-over, source by source."""
        hands_over = not self._partner_fetches(game, chef, dispensers)
        for s, d, claim in self._sources(game, chef, dispensers, obj, extra):
            for p, (n, tick) in game.pots.items():
                direct = self._reach(game, chef, p) < INF
                if direct:
                    cost = d + self._hop(self._region(game, chef), s, p)
                elif self._partner_takes(game, chef, claim) or not hands_over:
                    continue
                else:
                    cost = d + self._handover(game, chef, s, [p], obj)[1]
                if cost < INF:
                    yield Fetch(s, claim, p, n, tick, cost, direct)

    def _fetch_dish_tasks(self, game: Game, chef: int, extra: int) -> list[Task]:
        """Dishes, for pots with a soup on the way (fetched directly or handed over)."""
        tasks: list[Task] = []
        for s, claim, p, n, tick, cost, direct in self._fetches(game, chef, self.geo.dish_dispensers, DISH, extra):
            if n == 0 and tick < 0:
                continue
            source_claim = (claim,) if claim is not None else ("dish_disp",)
            if direct:
                kind, claims = "fetch_dish", (("dish", p), "dish_total") + source_claim
            else:
                kind, claims = "hand_fetch_dish", ("dish_total",) + source_claim
            eta = self._eta(n, tick)
            if eta <= cost + DISH_URGENCY_SLACK:
                tier = TIER_FETCH_DISH_URGENT
            elif tick >= 0 or self._partner_fills(game, chef, p):
                tier = TIER_FETCH_DISH
            else:
                tier = TIER_DISH_FOR_SOLE_FILLER
            tasks.append(Task(tier - cost - ETA_WEIGHT * max(0, eta - cost), kind, s, claims))
        return tasks

    def _fetch_onion_tasks(self, game: Game, chef: int, extra: int) -> list[Task]:
        """Onions, for filling pots now or, at a lower tier, for the next soup of a busy pot."""
        tasks: list[Task] = []
        for s, claim, p, n, tick, cost, direct in self._fetches(game, chef, self.geo.onion_dispensers, ONION, extra):
            filling = tick < 0 and n < ONIONS_PER_SOUP
            claims: tuple[Hashable, ...]
            if direct:
                kind = "fetch_onion"
                claims = (("onion", p), "onion_total") if filling else ("future",)
            else:
                kind = "hand_fetch_onion"
                claims = ("onion_total",) if filling else ("future",)
            if claim is not None:
                claims += (claim,)
            else:
                claims += ("onion_disp",) if filling else ("future_disp",)
            if filling:
                tasks.append(Task(TIER_FETCH_ONION - cost + n * ONION_FILL_BONUS, kind, s, claims))
            else:
                future_kind = "fetch_future" if kind == "fetch_onion" else kind
                tasks.append(Task(TIER_FUTURE_ONION - cost, future_kind, s, claims))
        return tasks
