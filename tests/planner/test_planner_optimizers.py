"""M-GA and M-PSO minimize, keep to their box, and are deterministic for a generator seed."""

from __future__ import annotations

import numpy as np
import pytest

from companion.planner import GAParams, PSOParams
from companion.planner.optimizers import make_optimizer, roulette


def _run(algorithm: str, seed: int, generations: int = 60) -> tuple[np.ndarray, float]:
    lo, hi = np.full(4, -5.0), np.full(4, 5.0)
    opt = make_optimizer(
        algorithm, lo, hi, 30, GAParams(selection_pressure=4.0), PSOParams(), np.random.default_rng(seed)
    )
    for _ in range(generations):
        x = opt.ask()
        assert np.all(x >= lo) and np.all(x <= hi)
        opt.tell(np.sum((x - 1.5) ** 2, axis=1))
    return opt.best_x, opt.best_cost


@pytest.mark.parametrize("algorithm", ["mga", "mpso"])
def test_minimizes_a_sphere(algorithm: str) -> None:
    x, cost = _run(algorithm, 0)
    assert cost < 0.05
    np.testing.assert_allclose(x, 1.5, atol=0.2)


@pytest.mark.parametrize("algorithm", ["mga", "mpso"])
def test_deterministic(algorithm: str) -> None:
    a, b = _run(algorithm, 3, 10), _run(algorithm, 3, 10)
    np.testing.assert_array_equal(a[0], b[0])


def test_paper_parameters_are_the_defaults() -> None:
    ga, pso = GAParams(), PSOParams()
    assert (ga.selection_pressure, ga.crossover_extension, ga.mutation_rate) == (0.1, 0.02, 0.1)
    assert (pso.inertia, pso.cognitive, pso.social) == (1.45, 2.99, 2.99)


def test_the_roulette_draws_what_numpy_choice_draws() -> None:
    prob = np.random.default_rng(3).random(32)
    prob /= prob.sum()
    ours, numpy_s = np.random.default_rng(11), np.random.default_rng(11)
    for size in (1, 16, 17):
        np.testing.assert_array_equal(roulette(ours, prob, size), numpy_s.choice(32, size=size, p=prob))
    assert ours.random() == numpy_s.random()  # the same stream consumed
