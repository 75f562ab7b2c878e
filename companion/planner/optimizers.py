"""M-GA (Algorithm 2) and M-PSO (Algorithm 1) as ask/tell minimizers over a box, shared by both strategies.

The caller evaluates each asked batch in one call and decides when to stop (generation budget, stall, deadline),
which is what makes the planner anytime. Costs are minimized; a penalized (infeasible) member simply has a
large finite cost.
"""

from __future__ import annotations

import logging
from typing import Protocol

import numpy as np
import numpy.typing as npt

from companion.planner.request import Algorithm, GAParams, PSOParams

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)


class Optimizer(Protocol):
    evaluations: int
    generations: int

    def ask(self) -> FloatArray: ...

    def tell(self, cost: FloatArray) -> None: ...

    @property
    def best_x(self) -> FloatArray: ...

    @property
    def best_cost(self) -> float: ...

    def ranked(self) -> FloatArray:
        """The current members, best first (GA: the population; PSO: the personal bests)."""
        ...


def _initial(
    lo: FloatArray, hi: FloatArray, size: int, rng: np.random.Generator, seed_x: FloatArray | None
) -> FloatArray:
    """Eq. (28): uniform in the box; rows of ``seed_x`` (the previous best, "initialize with the global best") first."""
    x = rng.uniform(lo, hi, size=(size, lo.shape[0]))
    if seed_x is not None:
        rows = np.atleast_2d(seed_x)[:size]
        x[: rows.shape[0]] = np.clip(rows, lo, hi)
    return x


def roulette(rng: np.random.Generator, prob: FloatArray, size: int) -> npt.NDArray[np.intp]:
    """``rng.choice(len(prob), size, p=prob)``, the same draws without its argument checks (4x faster at 32)."""
    cdf = np.cumsum(prob)
    cdf /= cdf[-1]
    picks: npt.NDArray[np.intp] = np.searchsorted(cdf, rng.random(size), side="right")
    return picks


class MGA:
    """Real-coded GA: roulette selection ``p ~ exp(-eta_s e / mean e)``, blend crossover (31), gene mutation (32).

    Survivors are the best of parents and children together, so the best member never gets worse.
    """

    def __init__(
        self,
        lo: FloatArray,
        hi: FloatArray,
        population: int,
        params: GAParams,
        rng: np.random.Generator,
        seed_x: FloatArray | None = None,
    ) -> None:
        self._lo, self._hi, self._p, self._rng = lo, hi, params, rng
        self._pop = _initial(lo, hi, population, rng, seed_x)
        self._cost: FloatArray | None = None
        self._children: FloatArray | None = None
        self.evaluations = 0
        self.generations = 0

    def ask(self) -> FloatArray:
        if self._cost is None:
            return self._pop
        self._children = self._offspring(self._cost)
        return self._children

    def tell(self, cost: FloatArray) -> None:
        self.evaluations += cost.shape[0]
        if self._cost is None or self._children is None:
            self._cost = cost
        else:
            pop = np.concatenate([self._pop, self._children])
            allc = np.concatenate([self._cost, cost])
            keep = np.argsort(allc, kind="stable")[: self._pop.shape[0]]
            self._pop, self._cost = pop[keep], allc[keep]
            self.generations += 1
        order = np.argsort(self._cost, kind="stable")
        self._pop, self._cost = self._pop[order], self._cost[order]

    def _offspring(self, cost: FloatArray) -> FloatArray:
        n, dim = self._pop.shape
        p, rng = self._p, self._rng
        mean = float(np.mean(cost))
        rel = cost / mean if mean > 0.0 else cost - float(np.min(cost))
        weights = np.exp(-p.selection_pressure * (rel - float(np.min(rel))))
        prob = weights / np.sum(weights)
        half = (n + 1) // 2
        a = self._pop[roulette(rng, prob, half)]
        b = self._pop[roulette(rng, prob, half)]
        g = rng.uniform(-p.crossover_extension, 1.0 + p.crossover_extension, size=(half, dim))
        children = np.concatenate([g * a + (1.0 - g) * b, g * b + (1.0 - g) * a])[:n]
        mutate = rng.random(children.shape) < p.mutation_rate
        children = children + mutate * (p.mutation_scale * (self._hi - self._lo)) * rng.standard_normal(children.shape)
        clipped: FloatArray = np.clip(children, self._lo, self._hi)
        return clipped

    @property
    def best_x(self) -> FloatArray:
        best: FloatArray = self._pop[0]
        return best

    @property
    def best_cost(self) -> float:
        return float(self._cost[0]) if self._cost is not None else float("inf")

    def ranked(self) -> FloatArray:
        return self._pop


class MPSO:
    """PSO with eqs. (26)-(27): inertia discounted by eta_d each iteration, rates limited to +-0.2 of the range."""

    def __init__(
        self,
        lo: FloatArray,
        hi: FloatArray,
        population: int,
        params: PSOParams,
        rng: np.random.Generator,
        seed_x: FloatArray | None = None,
    ) -> None:
        self._lo, self._hi, self._p, self._rng = lo, hi, params, rng
        self._x = _initial(lo, hi, population, rng, seed_x)
        self._v = np.zeros_like(self._x)
        self._vmax = params.velocity_limit * (hi - lo)
        self._inertia = params.inertia
        self._pbest = self._x.copy()
        self._pcost = np.full(population, np.inf)
        self._g = 0
        self._started = False
        self.evaluations = 0
        self.generations = 0

    def ask(self) -> FloatArray:
        if self._started:
            p, rng = self._p, self._rng
            r1, r2 = rng.random(self._x.shape), rng.random(self._x.shape)
            gbest = self._pbest[self._g]
            v = self._inertia * self._v + r1 * p.cognitive * (self._pbest - self._x) + r2 * p.social * (gbest - self._x)
            self._v = np.clip(v, -self._vmax, self._vmax)
            self._x = np.clip(self._x + self._v, self._lo, self._hi)
            self._inertia *= p.inertia_discount
        self._started = True
        return self._x

    def tell(self, cost: FloatArray) -> None:
        self.evaluations += cost.shape[0]
        better = cost < self._pcost
        self._pbest[better] = self._x[better]
        self._pcost[better] = cost[better]
        self._g = int(np.argmin(self._pcost))
        if self.evaluations > cost.shape[0]:
            self.generations += 1

    @property
    def best_x(self) -> FloatArray:
        best: FloatArray = self._pbest[self._g]
        return best

    @property
    def best_cost(self) -> float:
        return float(self._pcost[self._g])

    def ranked(self) -> FloatArray:
        return self._pbest[np.argsort(self._pcost, kind="stable")]


def make_optimizer(
    algorithm: Algorithm,
    lo: FloatArray,
    hi: FloatArray,
    population: int,
    ga: GAParams,
    pso: PSOParams,
    rng: np.random.Generator,
    seed_x: FloatArray | None = None,
) -> Optimizer:
    if algorithm == "mga":
        return MGA(lo, hi, population, ga, rng, seed_x)
    return MPSO(lo, hi, population, pso, rng, seed_x)
