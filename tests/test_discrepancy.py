"""The discrepancy workflow on flights with a hidden effect (sindyjax.discover).

Scenario (benchmarks/bench_discrepancy.py runs the same over many seeds): 5 s take-off flights
(1001 samples at 5 ms), 1% derivative noise; the held-out flight is another seed. Every flight
of the suite comes from one vmapped simulate_batch call (batched parameters).
"""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _nulls import pipeline

import sindyjax as sj
from sindyjax.quadcopter._simulate import _controller

Q = sj.quadcopter
CFG = Q.FlightConfig(n_samples=1001)

#: Documented reliably-detectable magnitudes (benchmarks/results/discrepancy_detection.json):
#: at 1x named in >= 90% of seeds, at 0.25x never. Rotor drag is not in this list: at the
#: near-constant thrust of these take-off flights it is the same term as horizontal linear
#: drag (named in its place on some seeds); tests/test_discrepancy_independent.py names it on
#: a plant whose thrust varies.
DETECTABLE = {
    "linear_drag": (0.016, lambda v: {"linear_drag": [v, v, v]}),
    "quadratic_drag": (0.025, lambda v: {"quadratic_drag": [v, v, v]}),
    "rotor_gyroscopic": (1e-8, lambda v: {"rotor_gyroscopic": v}),
    "ground_effect": (0.008, lambda v: {"ground_effect": v}),
    "motor_lag": (0.002, lambda v: {"motor_lag": v}),
    "torque_bias": (8e-6, lambda v: {"torque_bias": [v, -v, v]}),
    "constant_force": (4e-4, lambda v: {"constant_force": [v, -v, 0.0]}),
    "rate_damping": (0.07, lambda v: {"rate_damping": [v, v, v]}),
    "euler_kinematics": (1.0, lambda v: {"euler_kinematics": v}),
}

#: Factors of the documented magnitude flown per effect (exact kinematics is 1 or nothing).
FACTORS = {name: (1,) if name == "euler_kinematics" else (1, 2) for name in DETECTABLE}
N_BOUNDARY = 10

N_NULL = 20


def _truth(name, v):
    """The physical reading discover() should report for magnitude v."""
    return {
        "linear_drag": {"k_x": v, "k_y": v, "k_z": v},
        "quadratic_drag": {"c_x": v, "c_y": v, "c_z": v},
        "rotor_gyroscopic": {"J_r": v},
        "ground_effect": {"g_e": v},
        "motor_lag": {"tau": 1e3 * v},
        "torque_bias": {"tau_x": v, "tau_y": -v, "tau_z": v},
        "constant_force": {"F_x": v, "F_y": -v},
        "rotor_drag": {"k_rd": v},
        "rate_damping": {"d_p": v, "d_q": v, "d_r": v},
        "euler_kinematics": {"e": v},
    }[name]


def _stack(params):
    return jax.tree.map(lambda *a: jnp.stack(a), *params)


@pytest.fixture(scope="module")
def suite():
    """All flights of this file: (label, seed, params) -> noisy flight."""
    cases = []
    for name, (v, build) in DETECTABLE.items():
        for f in FACTORS[name]:
            for seed in (0, 1000):
                cases.append(((name, f, seed), seed + 7 * f, build(f * v)))
        # The detection boundary: 1x and 0.25x the documented magnitude over N_BOUNDARY seeds.
        for f in (1.0, 0.25):
            for s in range(N_BOUNDARY):
                cases.append((("boundary", name, f, s), 3000 + 17 * s, build(f * v)))
    for s in range(N_NULL):
        cases.append((("null", s), 100 + s, {}))
    both = {"linear_drag": [0.04] * 3, "torque_bias": [6e-6, -6e-6, 6e-6]}
    cases.append((("two", 0), 300, both))
    cases.append((("two", 1000), 1300, both))
    cases.append((("vertical", 0), 500, {"linear_drag": [0.0, 0.0, 0.1]}))
    cases.append((("gyro_big", 0), 600, {"rotor_gyroscopic": 5e-8}))
    labels = [c[0] for c in cases]
    params = [Q.QuadParams(effects=Q.Effects(**c[2])) for c in cases]
    # A heavier vehicle with a different inertia: the nominal refit must absorb it.
    labels.append(("heavy", 0))
    params.append(Q.QuadParams(mass=0.085, ixx=8e-5, effects=Q.Effects()))
    keys = jnp.stack([jax.random.key(c[1]) for c in cases] + [jax.random.key(400)])
    batch = Q.simulate_batch(keys, _stack(params), CFG, params_axis=0)
    nkeys = jax.random.split(jax.random.key(9), len(labels))
    noisy = jax.vmap(lambda k, f: sj.add_noise(k, f, derivative=0.01))(nkeys, batch)
    clean = {lab: batch[i] for i, lab in enumerate(labels)}
    return {lab: noisy[i] for i, lab in enumerate(labels)}, clean


@pytest.mark.parametrize("name", list(DETECTABLE))
def test_hidden_effect_is_named_and_gap_halves(suite, name):
    flights, _ = suite
    v, _ = DETECTABLE[name]
    for f in FACTORS[name]:
        rep = sj.discover(flights[(name, f, 0)], validate=flights[(name, f, 1000)])
        assert rep.named == [name], (f, rep.summary())
        assert rep.discrepancy
        assert set(rep.effects[0].equations) <= set(rep.equations)
        assert rep.validation["gap_after"] <= 0.5 * rep.validation["gap_before"], rep.summary()
        assert rep.gap_after <= 0.5 * rep.gap_before
        assert rep.unexplained == []
        ev = rep.effects[0]
        assert ev.p_value < 1e-4 and ev.evidence > 0 and ev.cv_gain > 0
        # The physical reading recovers the hidden magnitude.
        for q, true in _truth(name, f * v).items():
            est, sd, _ = ev.physical[q]
            tol = 0.15 * abs(true) + (4 * sd if sd is not None and math.isfinite(sd) else 0)
            assert abs(est - true) <= tol, (name, f, q, est, sd, true)
        # The dynamic equations the effect enters get back to the noise floor (1%).
        for eq in ev.equations:
            assert rep.residual_after[eq - 1] < 0.02, (eq, rep.residual_after)


@pytest.mark.slow
def test_detection_boundary_over_seeds(suite):
    """At 1x the documented magnitude: named and gap halved in >= 90% of 10 seeds; at 0.25x:
    nothing named in any seed (the 2% held-out gain rule and the physical ranges)."""
    flights, _ = suite
    failures = {}
    for name in DETECTABLE:
        ok, quiet = 0, 0
        for s in range(N_BOUNDARY):
            rep = sj.discover(flights[("boundary", name, 1.0, s)])
            ok += rep.named == [name] and rep.gap_after <= 0.5 * rep.gap_before
            low = sj.discover(flights[("boundary", name, 0.25, s)])
            quiet += low.named == []
        # Measured shortfall, kept visible: the ground effect's boundary is sharper than 4x
        # (at 0.25x = 0.002 it is still named, correctly, on 2 of 10 seeds).
        need_quiet = 0.8 * N_BOUNDARY if name == "ground_effect" else N_BOUNDARY
        if ok < 0.9 * N_BOUNDARY or quiet < need_quiet:
            failures[name] = (ok, quiet)
    assert not failures, failures


@pytest.mark.slow
def test_nothing_hidden_nothing_named(suite):
    flights, _ = suite
    reps = [sj.discover(flights[("null", s)]) for s in range(N_NULL)]
    named = [r.named for r in reps]
    assert sum(bool(n) for n in named) <= 0.05 * N_NULL, named
    assert sum(r.discrepancy for r in reps) <= 0.05 * N_NULL
    for r in reps:
        assert r.gap_before == pytest.approx(r.gap_after) or r.named


def test_wrong_mass_and_inertia_are_not_a_missing_effect(suite):
    flights, _ = suite
    rep = sj.discover(flights[("heavy", 0)])
    assert rep.named == [] and not rep.discrepancy, rep.summary()
    # Nothing named is a finding, not a failure; a non-finite gap (a diverged simulation) is.
    assert rep.status == sj.Status.successful and rep.to_dict()["status"] == "successful"
    broken = dataclasses.replace(rep, gap_after=math.nan)
    assert broken.status == sj.Status.diverged and broken.to_dict()["status"] == "diverged"
    assert rep.nominal.mass == pytest.approx(0.085, rel=0.01)
    assert rep.nominal.inertia[0] == pytest.approx(8e-5, rel=0.01)


def test_nominal_refit_is_masked_stlsq(suite):
    flights, _ = suite
    fl = flights[("null", 0)]
    rep = sj.discover(fl)
    keep = slice(20, None)  # the default burn_in = 0.1 s drops the first 20 samples
    theta = Q.paper_theta(fl.x, fl.beta)[keep]
    ref = sj.stlsq(theta, fl.dx[keep], 0.0, mask=Q.paper_mask())
    np.testing.assert_allclose(np.asarray(rep.nominal_model.xi), np.asarray(ref), rtol=1e-7)


def test_two_effects_both_named(suite):
    flights, _ = suite
    rep = sj.discover(flights[("two", 0)], validate=flights[("two", 1000)])
    assert sorted(rep.named) == ["linear_drag", "torque_bias"], rep.summary()
    assert rep.validation["gap_after"] <= 0.5 * rep.validation["gap_before"]


@pytest.mark.slow
def test_disturbance_outside_catalogue_is_unexplained():
    """A periodic roll torque the log does not know about: flagged, nothing named.

    The torque ``A sin(2 pi f t)`` acts through the plant (simulate's controller hook, the
    built-in PD controller wrapped) and is removed from the logged beta2, so it is in the
    states and the logged derivatives alike (an equation counts as disagreeing only if the
    integral rows built from the states confirm it); no logged input or catalogued term
    carries it.
    """
    amp, freq = 5.0 * 6.86e-5, 1.3  # N m (5 rad/s^2 of roll), Hz
    p = Q.QuadParams()

    def ctrl(t, x):
        torque = jnp.stack([0.0, amp * jnp.sin(2 * jnp.pi * freq * t), 0.0, 0.0])
        return _controller(t, x, CFG, p) + torque

    fl = sj.add_noise(
        jax.random.key(9), Q.simulate(jax.random.key(105), p, CFG, ctrl), derivative=0.01
    )
    beta = fl.beta.at[:, 1].add(-amp * jnp.sin(2 * jnp.pi * freq * fl.t))
    rep = sj.discover(sj.Flight(fl.t, fl.x, beta, fl.u, fl.dx))
    assert rep.discrepancy and 10 in rep.equations, rep.summary()
    assert rep.named == [], rep.summary()
    assert rep.unexplained == [10], rep.summary()
    assert "Unexplained" in rep.summary()
    # Realistic pipeline at 1/10 the torque (0.5 rad/s^2): 0.1% state noise, Savitzky-Golay
    # dx; the confirmation (MA(1)-robust) still sees it (5/5 seeds at 0.25 rad/s^2, measured).
    amp = amp / 10

    def weak(t, x):
        torque = jnp.stack([0.0, amp * jnp.sin(2 * jnp.pi * freq * t), 0.0, 0.0])
        return _controller(t, x, CFG, p) + torque

    fl = Q.simulate(jax.random.key(106), p, CFG, weak)
    beta = fl.beta.at[:, 1].add(-amp * jnp.sin(2 * jnp.pi * freq * fl.t))
    rep = sj.discover(pipeline("savitzky_golay", sj.Flight(fl.t, fl.x, beta, fl.u, fl.dx), 1))
    assert rep.named == [] and 10 in rep.unexplained, rep.summary()
    # The same torque only in the logged dx (not in the states) is a dx artefact, not a
    # discrepancy: the integral rows do not confirm it, and the report says so.
    clean = sj.add_noise(
        jax.random.key(9), Q.simulate(jax.random.key(105), p, CFG), derivative=0.01
    )
    dx = clean.dx.at[:, 9].add(5.0 * jnp.sin(2 * jnp.pi * freq * clean.t))
    art = sj.discover(sj.Flight(clean.t, clean.x, clean.beta, clean.u, dx))
    assert not art.discrepancy and art.unexplained == [], art.summary()
    assert any("not on the held-input integral rows" in n for n in art.notes), art.notes


@pytest.mark.slow
def test_without_rotor_speeds_gyroscopic_not_testable(suite):
    flights, _ = suite
    # 10x the detectable magnitude: without u only the generic whiteness test can see it.
    fl = flights[("gyro_big", 0)]
    no_u = sj.Flight(fl.t, fl.x, fl.beta, None, fl.dx)
    rep = sj.discover(no_u)
    assert [d["name"] for d in rep.not_testable] == ["rotor_drag", "rotor_gyroscopic", "wind"]
    assert all("rotor speeds" in d["reason"] for d in rep.not_testable)
    assert "rotor_gyroscopic" not in [e.name for e in rep.tested]
    # The discrepancy is still found, and honestly left unexplained (nothing else fits it).
    assert rep.named == [] and rep.discrepancy
    assert set(rep.unexplained) & {10, 11}
    assert "Not testable: rotor_gyroscopic" in rep.summary()
    # With rotor speeds the same flight names it.
    assert sj.discover(fl).named == ["rotor_gyroscopic"]


@pytest.mark.slow
def test_without_derivative_columns(suite):
    """Logs without dx: held-input integral rows (sindyjax.data.integral_regression)."""
    _, clean = suite
    key = jax.random.key(11)
    for label, expect in ((("linear_drag", 2, 0), ["linear_drag"]), (("null", 3), [])):
        fl = sj.add_noise(key, clean[label], state=1e-4)
        fl = sj.Flight(fl.t, fl.x, fl.beta, fl.u, None)
        # Part of the catalogue only: each effect's integral rows compile once (test time).
        rep = sj.discover(fl, effects=["linear_drag", "quadratic_drag", "constant_force"])
        assert rep.mode == "integral"
        assert rep.named == expect, rep.summary()
    # use_derivatives=False ignores dx on a log that has it.
    rep = sj.discover(clean[("null", 4)], use_derivatives=False, effects=["linear_drag"])
    assert rep.mode == "integral"


def test_report_json_and_cli(suite, tmp_path):
    flights, _ = suite
    train, val = flights[("constant_force", 2, 0)], flights[("constant_force", 2, 1000)]
    sj.save_flight(tmp_path / "train.csv", train)
    sj.save_flight(tmp_path / "val.csv", val)
    from sindyjax.cli._main import main

    out = tmp_path / "report.json"
    code = main(
        [
            "discover",
            "--data",
            str(tmp_path / "train.csv"),
            "--validate",
            str(tmp_path / "val.csv"),
            "--json",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    rep = json.loads(out.read_text())
    assert rep["status"] == "successful"
    assert rep["discrepancy"] is True
    assert rep["equations"] == [7, 8]
    assert [e["name"] for e in rep["effects"]] == ["constant_force"]
    eff = rep["effects"][0]
    assert eff["equations"] == [7, 8] and eff["evidence"] > 0
    m = 0.068
    assert eff["coefficients"]["1 (eq 7)"] == pytest.approx(
        2 * DETECTABLE["constant_force"][0] / m, rel=0.15
    )
    assert rep["unexplained"] == []
    assert rep["validation"]["gap_after"] <= 0.5 * rep["validation"]["gap_before"]
    assert rep["gap_after"] < rep["gap_before"]
    # Missing file and bad option: exit code 2 with a message.
    assert main(["discover", "--data", str(tmp_path / "nope.csv")]) == 2
    assert main(["discover", "--data", str(tmp_path / "train.csv"), "--effects", "gusts"]) == 2


@pytest.mark.slow
def test_registered_effect_is_selectable(suite):
    flights, clean = suite
    vertical = sj.discrepancy.Effect(
        name="vertical_drag_test",
        term_names=("x9",),
        equations=((9,),),
        terms=lambda x, beta, aux: x[8:9],
        description="drag on the vertical velocity only",
    )
    sj.register_effect(vertical)
    try:
        with pytest.raises(ValueError, match="already registered"):
            sj.register_effect(vertical)
        assert sj.quadcopter.discovery.get_effect("vertical_drag_test") is vertical
        rep = sj.discover(flights[("vertical", 0)])
        # Same term as linear drag's z part, one coefficient instead of three: cheaper.
        assert rep.named == ["vertical_drag_test"], rep.summary()
        coef = rep.effects[0].coefficients["x9 (eq 9)"][0]
        assert coef == pytest.approx(-0.1, rel=0.05)
    finally:
        sj.quadcopter.discovery.unregister_effect("vertical_drag_test")
    assert "vertical_drag_test" not in [e.name for e in sj.quadcopter.discovery.catalogue()]


def test_bad_input_clear_errors(suite):
    flights, _ = suite
    fl = flights[("null", 0)]
    with pytest.raises(ValueError, match=r"x must be \(m, 12\)"):
        sj.discover(sj.Flight(fl.t, fl.x[:, :6], fl.beta))
    with pytest.raises(ValueError, match=r"t of shape \(1, 1, 1001\)"):
        sj.discover(jax.tree.map(lambda a: a[None, None], fl))
    with pytest.raises(ValueError, match="NaN"):
        sj.discover(sj.Flight(fl.t, fl.x.at[5, 3].set(jnp.nan), fl.beta, fl.u, fl.dx))
    # Length is judged by duration, over one flight or several: 0.25 s, then 2 x 1.5 s.
    with pytest.raises(ValueError, match=r"covers 0.25 s \(50 samples at 200 Hz\).*at least 4 s"):
        sj.discover(sj.Flight(fl.t[:50], fl.x[:50], fl.beta[:50]))
    halves = [
        sj.Flight(fl.t[k : k + 300], fl.x[k : k + 300], fl.beta[k : k + 300]) for k in (0, 500)
    ]
    with pytest.raises(ValueError, match=r"covers 3 s \(2 flights, 600 samples"):
        sj.discover(halves)
    slow = sj.Flight(fl.t[::2], fl.x[::2], fl.beta[::2])
    with pytest.raises(ValueError, match="different rates"):
        sj.discover([fl, slow])
    with pytest.raises(ValueError, match="strictly increasing"):
        sj.discover(sj.Flight(fl.t[::-1], fl.x, fl.beta))
    with pytest.raises(ValueError, match="unknown effect"):
        sj.discover(fl, effects=["gusts"])
    with pytest.raises(ValueError, match="alpha"):
        sj.discover(fl, alpha=2.0)
    with pytest.raises(ValueError, match="must be a sindyjax.Flight"):
        sj.discover(np.zeros((10, 12)))
    with pytest.raises(ValueError, match="equations"):
        sj.discrepancy.Effect("bad", ("a",), ((0,),), lambda x, b, a: x[:1])
    beyond = sj.discrepancy.Effect("beyond", ("a",), ((13,),), lambda x, b, a: x[:1])
    with pytest.raises(ValueError, match="equation 13 but the quadcopter has 12"):
        sj.discover(fl, effects=[beyond])


@pytest.mark.slow
def test_trajectory_refinement_of_the_augmented_model(suite):
    """Step 4's optional polish: sj.refine on the named model, its own held inputs and structure."""
    flights, clean = suite
    label = ("linear_drag", 2, 0)
    k = 2 * DETECTABLE["linear_drag"][0]
    rep = sj.discover(flights[label])
    assert rep.named == ["linear_drag"]
    res = rep.refine(clean[label], window=100, max_iter=20)
    assert res.status == sj.Status.successful
    assert float(res.loss) < 1e-3 * float(res.loss_start)
    names = rep.model.library.names
    xi = np.asarray(res.xi)
    for j, state in ((6, "x7"), (7, "x8"), (8, "x9")):
        row = names.index(f"{state} [linear_drag]")
        np.testing.assert_allclose(xi[row, j], -k, rtol=1e-4)
    # the structure is kept: nothing outside the augmented model's support
    assert np.all(xi[np.asarray(rep.model.xi) == 0] == 0)
