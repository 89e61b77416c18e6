"""discover() on flights it did not generate: an independent NumPy multirotor (tests/_plant.py).

The plant shares no formula with the simulator or the catalogue (rotation matrices, its own
0.5 kg "+" vehicle, mixer, controller and body-frame aerodynamics), so a formula error shared
by the catalogue and sindyjax's simulator cannot cancel here. Logs carry no derivatives
(integral rows) and white state noise relative to each channel's standard deviation.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _plant import INERTIA, MASS, RATE_DAMPING, ROTOR_DRAG, fly

import sindyjax as sj

TRUE = {"rotor_drag", "rate_damping", "euler_kinematics"}


def _log(t, x, beta, u, noise, seed):
    fl = sj.Flight(jnp.asarray(t), jnp.asarray(x), jnp.asarray(beta), jnp.asarray(u), None)
    return sj.add_noise(jax.random.key(seed), fl, state=noise)


@pytest.fixture(scope="module")
def real():
    """Rotor drag 0.47 1/s at hover, rate damping 1.7 1/s, exact kinematics; 0.1% noise."""
    return sj.discover(_log(*fly(0), 1e-3, 1))


def test_real_effects_named_with_their_readings(real):
    assert set(real.named) == TRUE, real.summary()
    ph = {e.name: e.physical for e in real.effects}
    assert ph["rotor_drag"]["k_rd"][0] == pytest.approx(ROTOR_DRAG, rel=0.02)
    assert ph["rate_damping"]["d_p"][0] == pytest.approx(RATE_DAMPING[0], rel=0.02)
    assert ph["rate_damping"]["d_q"][0] == pytest.approx(RATE_DAMPING[1], rel=0.02)
    assert abs(ph["rate_damping"]["d_r"][0]) < 0.05
    assert ph["euler_kinematics"]["e"][0] == pytest.approx(1.0, abs=0.02)
    assert real.unexplained == [] and real.rejected == ()
    # Never near the ground: the ground effect is not even testable.
    assert [d["name"] for d in real.not_testable] == ["ground_effect"]


def test_vehicle_constants_of_the_augmented_model(real):
    """Item 7: mass and inertias in `physical` (and the JSON) within 2% of the truth."""
    js = real.to_dict()["physical"]
    assert js["mass"]["value"] == pytest.approx(MASS, rel=0.02) and js["mass"]["identified"]
    for i, item in enumerate(js["inertia"]):
        assert item["value"] == pytest.approx(INERTIA[i], rel=0.02)
        assert item["identified"]
    assert js["effects"]["rotor_drag"]["k_rd"]["value"] == pytest.approx(ROTOR_DRAG, rel=0.02)
    assert real.gap_after < 0.1 * real.gap_before


@pytest.fixture(scope="module")
def noisy():
    """The same vehicle at 3% state noise: noise dominates the held-out error."""
    return sj.discover(_log(*fly(0), 3e-2, 1))


@pytest.mark.slow
def test_real_effects_named_at_3_percent_noise(noisy):
    """Item 3 at 3%: named on the signal scale of the practical-significance rule (they remove
    < 1% of the held-out error, noise dominates, but 5-10% of the signal RMS)."""
    assert set(noisy.named) == TRUE, noisy.summary()
    ph = {e.name: e.physical for e in noisy.effects}
    assert ph["rotor_drag"]["k_rd"][0] == pytest.approx(ROTOR_DRAG, rel=0.05)
    assert ph["rate_damping"]["d_p"][0] == pytest.approx(RATE_DAMPING[0], rel=0.05)
    assert ph["rate_damping"]["d_q"][0] == pytest.approx(RATE_DAMPING[1], rel=0.05)
    assert ph["euler_kinematics"]["e"][0] == pytest.approx(1.0, abs=0.05)
    for e in noisy.effects:
        assert e.explainable_gain >= 0.5 and e.size >= 0.03, e
        if e.name != "rate_damping":  # rate damping still gains 3.5% of the error
            assert e.cv_gain < 0.01, e
    assert noisy.unexplained == []


@pytest.mark.slow
def test_rotor_drag_and_linear_drag_separability(real, noisy):
    """Item 2: on a 5 s near-hover flight (rotor speeds vary by 3%) at 3% noise, rotor drag
    adds nothing once linear drag is in (their columns correlate 0.999): the report says
    "not separable", naming both. The same vehicle separates them at 0.1% noise, and at 3%
    noise on a 15 s flight (measured p = 2e-2 at 5 s, 8e-10 at 15 s; a larger thrust
    excitation alone does not help at this noise: p = 0.04 with 30% rotor-speed variation)."""
    pairs = [set(i["effects"]) for i in noisy.identifiability if "effects" in i]
    assert {"rotor_drag", "linear_drag"} in pairs, noisy.summary()
    assert "rotor_drag (named) and linear_drag are not separable" in noisy.summary()
    assert not [i for i in real.identifiability if "effects" in i], real.summary()
    long = sj.discover(_log(*fly(0, n=3001), 3e-2, 1))
    assert "rotor_drag" in long.named
    assert not [i for i in long.identifiability if "linear_drag" in i.get("effects", ())]


def test_out_of_catalogue_moment_flags_the_biased_reading():
    """Item 3: rate damping 1.7 1/s next to a 1 rad/s^2 gusting roll torque. The gust pulls
    d_p off (1.34 measured); the held-out residual of eq 10 keeps structure, so the reading
    is flagged as possibly biased and eq 10 stays unexplained; d_q (eq 11) is unaffected."""
    rep = sj.discover(_log(*fly(0, gust=1.0), 1e-2, 1))
    assert set(rep.named) == TRUE, rep.summary()
    rd = next(e for e in rep.effects if e.name == "rate_damping")
    assert "possibly biased" in rd.caveat and "[10]" in rd.caveat, rep.summary()
    assert abs(rd.physical["d_p"][0] - RATE_DAMPING[0]) > 0.2
    assert rd.physical["d_q"][0] == pytest.approx(RATE_DAMPING[1], rel=0.02)
    assert rep.unexplained == [10], rep.summary()
    assert all(not e.caveat for e in rep.effects if e.name != "rate_damping")
    assert "Caveat: reading possibly biased" in rep.summary()


@pytest.mark.parametrize(
    "noise",
    [1e-3, pytest.param(1e-2, marks=pytest.mark.slow), pytest.param(3e-2, marks=pytest.mark.slow)],
)
def test_out_of_catalogue_effect_stays_unexplained(noise):
    """Item 3: rotor drag (catalogued) next to a gusting roll torque (not catalogued).

    No rate damping in this vehicle. Whatever is named is a real effect with its true reading;
    nothing is named in the rate equations the gust perturbs; where the gust is detected it
    is reported unexplained in eq 10.
    """
    rep = sj.discover(_log(*fly(3, gust=8.0, damping=[0.0, 0.0, 0.0]), noise, 7))
    assert set(rep.named) <= {"rotor_drag", "euler_kinematics"}, rep.summary()
    for e in rep.effects:
        if e.name == "rotor_drag":
            assert e.physical["k_rd"][0] == pytest.approx(ROTOR_DRAG, rel=0.1)
        else:
            assert e.physical["e"][0] == pytest.approx(1.0, abs=0.1)
    assert 10 in rep.unexplained, rep.summary()
    assert not set(rep.unexplained) - {10, 11}, rep.summary()
    assert set(rep.named) == {"rotor_drag", "euler_kinematics"}, rep.summary()
    assert "Unexplained discrepancy" in rep.summary()
    assert np.isfinite(rep.gap_after)


#: A centre of mass off the rotor plane's centre: constant body torques (N m) on the plant.
ROLL_PITCH_BIAS = (0.004, -0.003, 0.0)


@pytest.mark.parametrize("seed", [1, pytest.param(4, marks=pytest.mark.slow)])
def test_a_roll_and_pitch_torque_bias_is_named_with_its_reading(seed):
    """Constant roll and pitch torques (0.004 and -0.003 N m, 1.7 and 1.2 rad/s^2 on this
    vehicle) beside the plant's rate damping: both are named, the torques within 1% (the
    inertia the reading uses is the augmented model's own) and the damping within 2%."""
    rep = sj.discover(_log(*fly(seed, torque_bias=ROLL_PITCH_BIAS), 1e-3, seed + 1))
    assert set(rep.named) == TRUE | {"torque_bias"}, rep.summary()
    ph = {e.name: e.physical for e in rep.effects}
    for q, truth in zip(("tau_x", "tau_y"), ROLL_PITCH_BIAS, strict=False):
        assert ph["torque_bias"][q][0] == pytest.approx(truth, rel=0.01)
    assert abs(ph["torque_bias"]["tau_z"][0]) < 5e-5
    assert ph["rate_damping"]["d_p"][0] == pytest.approx(RATE_DAMPING[0], rel=0.02)
    assert rep.unexplained == []


@pytest.mark.slow
def test_with_a_yaw_torque_bias_the_pair_step_names_both_and_the_default_says_unexplained():
    """A yaw torque bias as well (0.001 N m) on a vehicle with no yaw damping: alone, rate
    damping absorbs it in eq 12 (d_r = -0.69 1/s, outside its range: rejected) and the torque
    bias alone carries a third of the explainable improvement (under the 50% rule), so the
    default names neither and says eqs 10-12 are unexplained, with no wrong reading. With the
    pair step (``pairs=True``) the two are named together, every reading within 1%."""
    bias = (0.004, -0.003, 0.001)
    log = _log(*fly(1, torque_bias=bias), 1e-3, 2)
    default = sj.discover(log)
    assert "torque_bias" not in default.named and "rate_damping" not in default.named
    assert default.unexplained == [10, 11, 12], default.summary()
    paired = sj.discover(log, pairs=True)
    assert set(paired.named) == TRUE | {"torque_bias"}, paired.summary()
    ph = {e.name: e.physical for e in paired.effects}
    for q, truth in zip(("tau_x", "tau_y", "tau_z"), bias, strict=True):
        assert ph["torque_bias"][q][0] == pytest.approx(truth, rel=0.01)
    assert ph["rate_damping"]["d_p"][0] == pytest.approx(RATE_DAMPING[0], rel=0.02)
    assert abs(ph["rate_damping"]["d_r"][0]) < 0.02
    assert paired.unexplained == []


@pytest.mark.parametrize("seed", [2, pytest.param(4, marks=pytest.mark.slow)])
def test_a_constant_force_is_named_as_one_not_as_a_wind(seed):
    """A constant horizontal force (a tether: 0.3 and -0.2 N) beside the plant's rotor drag.
    Near hover the wind's force through the rotor plane (6 coefficients) makes nearly the
    same columns, and it was named first, before the rotor drag, on 3 of 6 seeds (these two
    among them), with eq 7 unexplained. With every effect in, it adds nothing once the
    constant force is in, so it gives way: the force is named, within 0.2%, and the wind is
    rejected with that reason."""
    rep = sj.discover(_log(*fly(seed, force=(0.3, -0.2)), 1e-3, seed + 1))
    assert set(rep.named) == TRUE | {"constant_force"}, rep.summary()
    ph = {e.name: e.physical for e in rep.effects}
    assert ph["constant_force"]["F_x"][0] == pytest.approx(0.3, rel=0.002)
    assert ph["constant_force"]["F_y"][0] == pytest.approx(-0.2, rel=0.002)
    assert ph["rotor_drag"]["k_rd"][0] == pytest.approx(ROTOR_DRAG, rel=0.02)
    wind = [e for e in rep.rejected if e.name == "wind"]
    if wind:
        assert "gave way to constant_force" in wind[0].reason
    assert rep.unexplained == []
