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


@pytest.mark.parametrize("noise", [1e-3, 1e-2, 3e-2])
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
    if noise <= 1e-2:
        assert set(rep.named) == {"rotor_drag", "euler_kinematics"}, rep.summary()
    assert "Unexplained discrepancy" in rep.summary()
    assert np.isfinite(rep.gap_after)
