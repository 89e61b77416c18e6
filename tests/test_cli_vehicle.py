"""``sindyjax control``'s identified vehicle: one jitted program, same numbers as the eager path.

The command computes :func:`sindyjax.quadcopter.physical_parameters` and
:func:`sindyjax.quadcopter.identified_params` in one program (fewer programs to trace on every
run); it must give the Rolling Spider's own mass and inertias for the true coefficients, and a
non-physical model must still get the eager functions' error message, in both error modes.
"""

import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli._control import identified_vehicle


def test_true_coefficients_give_the_rolling_spider():
    spider = sj.quadcopter.rolling_spider()
    params, info = identified_vehicle(np.asarray(sj.quadcopter.true_xi()))
    want = [float(spider.ixx), float(spider.iyy), float(spider.izz)]
    np.testing.assert_allclose(info["inertia_kg_m2"], want, rtol=1e-12)
    np.testing.assert_allclose(info["mass_kg"], [float(spider.mass)] * 3, rtol=1e-12)
    assert info["plant_mass_kg"] == pytest.approx(float(spider.mass), rel=1e-12)
    # The rotor constants come from the preset, untouched.
    assert float(params.k_thrust) == float(spider.k_thrust)


@pytest.mark.parametrize("on_error", ["raise", "nan"])
def test_a_negative_inertia_gets_the_eager_message(monkeypatch, on_error):
    monkeypatch.setenv("EQX_ON_ERROR", on_error)
    xi = np.asarray(sj.quadcopter.true_xi().at[10, 9].multiply(-1.0))  # negative roll inertia
    with pytest.raises(ValueError, match=r"not a physical vehicle: ixx = -6.86e-05"):
        identified_vehicle(xi)
