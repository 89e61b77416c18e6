"""Realistic nulls: nothing hidden, logs through real noise pipelines (tests/_nulls.py).

False-alarm rate <= 5% over 20 seeds, counting both anything named and any equation flagged
(a discrepancy or "unexplained"), for dx from sj.differentiate (finite differences and
Savitzky-Golay, the smoothing that once read as a motor lag), AR(1) derivative noise and
quantised rate gyros. Before the integral-row confirmation (sindyjax/discrepancy/_select.py
``find``) nothing was named but 100% of these logs were flagged. The benchmark
(bench_discrepancy.py --nulls) runs every pipeline, integral rows and timestamp jitter
included, over more seeds.
"""

import jax
import jax.numpy as jnp
import pytest
from _nulls import pipeline

import sindyjax as sj

Q = sj.quadcopter
N = 20


@pytest.fixture(scope="module")
def clean():
    keys = jnp.stack([jax.random.key(20_000 + s) for s in range(N)])
    return Q.simulate_batch(keys, Q.QuadParams(), Q.FlightConfig(n_samples=1001))


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["finite_difference", "savitzky_golay", "ar1_derivative", "quantised_gyro"]
)
def test_false_alarm_rate(clean, name):
    reps = [sj.discover(pipeline(name, clean[s], s)) for s in range(N)]
    named = [r.named for r in reps if r.named]
    assert len(named) <= 0.05 * N, named
    flagged = [(s, r.equations, r.unexplained) for s, r in enumerate(reps) if r.discrepancy]
    assert len(flagged) <= 0.05 * N, flagged
    assert all(r.unexplained == [] or r.discrepancy for r in reps)
    # Nothing rejected is ever printed as named, and a lag artefact is never motor_lag.
    assert all("motor_lag" not in r.named for r in reps)
    # The derivative rows alone flag these logs (the differentiator's coloured error); the
    # report says why they are not a discrepancy.
    flagged_dx = [any("integral rows" in n for n in r.notes) or r.processing for r in reps]
    assert sum(bool(f) for f in flagged_dx) >= N // 2
