"""The fake's estimate errors: SITL-sized, bounded, seeded, and off when asked."""

from __future__ import annotations

import numpy as np

from companion.sim.controller import NedState
from companion.sim.estimator import EstimatorConfig, EstimatorModel

DT = 0.004


def truth(vz: float = 0.0) -> NedState:
    return NedState((0.0, 0.0, -10.0), (0.0, 0.0, vz), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def run(cfg: EstimatorConfig, seed: int, vz: float, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    m = EstimatorModel(cfg, np.random.default_rng(seed))
    alt, vel = [], []
    for _ in range(int(seconds / DT)):
        est = m.step(truth(vz), DT)
        alt.append(-est.pos[2] - 10.0)
        vel.append(est.vel[2] - vz)
    return np.array(alt), np.array(vel)


def test_altitude_error_is_sitl_sized_and_bounded() -> None:
    cfg = EstimatorConfig()
    errors = np.concatenate([run(cfg, seed, 0.0, 60.0)[0] for seed in range(4)])
    assert np.max(np.abs(errors)) <= cfg.max_altitude_bias_m + 1e-9
    assert 0.15 <= float(np.std(errors)) <= 0.6  # SITL: -0.4 .. +0.8 m at touchdown


def test_fast_sink_reads_more_descent() -> None:
    _, calm = run(EstimatorConfig(), 1, 0.3, 20.0)
    _, falling = run(EstimatorConfig(), 1, 4.0, 20.0)
    assert float(np.mean(falling[-1000:])) - float(np.mean(calm[-1000:])) > 0.1


def test_same_seed_same_errors_and_off_is_exact() -> None:
    a, _ = run(EstimatorConfig(), 7, 0.0, 5.0)
    b, _ = run(EstimatorConfig(), 7, 0.0, 5.0)
    assert np.array_equal(a, b)
    alt, vel = run(EstimatorConfig.off(), 7, 3.0, 5.0)
    assert not alt.any() and not vel.any()
