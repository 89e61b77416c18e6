"""The built-in effects of the discovery catalogue, with their physics and physical ranges.

Names, units and ranges are those of :data:`sindyjax.quadcopter.EFFECT_NAMES` (the
simulator's :class:`~sindyjax.quadcopter.Effects` uses the same vocabulary), so a flight
simulated with ``--effect NAME=VALUE`` is named ``NAME`` by :func:`sindyjax.discover`.

Physics and sources:

* ``linear_drag`` / ``quadratic_drag``: parasitic drag, linear (low Reynolds number, rotor
  inflow) and quadratic (form drag) in the inertial velocity.
* ``rotor_drag``: induced drag and blade flapping, a force in the rotor plane proportional to
  the rotor speed times the in-plane velocity, ``F_b = -k sum_i omega_i (v_bx, v_by, 0)``
  (P. Martin, E. Salaun, "The true role of accelerometer feedback in quadrotor control", ICRA
  2010; M. Faessler, A. Franchi, D. Scaramuzza, IEEE RA-L 3(2), 2018). It dominates the
  aerodynamics of real small quadrotors.
* ``rate_damping``: aerodynamic damping moments on the body rates from blade flapping and the
  rotors' inflow change under rotation (R. Mahony, V. Kumar, P. Corke, IEEE Robotics &
  Automation Magazine 19(3), 2012).
* ``euler_kinematics``: the paper's attitude kinematics (eqs 4-6) are the small-angle ones;
  the exact ZYX relation (B. L. Stevens, F. L. Lewis, *Aircraft Control and Simulation*)
  differs at large roll/pitch and yaw rate: a model-structure discrepancy of every real log.
* ``rotor_gyroscopic``: ``-omega x (0, 0, J_r Omega)`` (S. Bouabdallah, P. Murrieri,
  R. Siegwart, ICRA 2004).
* ``ground_effect``: I. C. Cheeseman, W. E. Bennett, ARC R&M 3021 (1955); testable only when
  the flight came within three rotor radii of the ground.
* ``motor_lag``: first-order rotor-speed response; the time constant is polished continuously
  over its search range and a reading at the range's edge is rejected.
* ``torque_bias`` / ``constant_force``: a centre-of-mass offset, a constant force (a steady
  wind on a linear drag, a tether).
* ``wind``: a steady wind ``w`` seen through the rotor drag on the airspeed. On ground speed
  the drag ``-k sum(omega) (v - w)_perp`` is the rotor drag plus ``k sum(omega) w_perp``, a
  force that is neither a drag nor constant, so neither ``rotor_drag`` nor
  ``constant_force`` alone explains a flight in wind. Its columns are the latter per unit
  of ``k w_x / m`` and ``k w_y / m``; with ``rotor_drag`` in the model it reads the wind
  itself. A constant force with a linear drag reads as a wind too (``constant_force`` uses
  ``linear_drag``).
"""

from __future__ import annotations

import weakref

import jax.numpy as jnp
import numpy as np

from ...discrepancy import Effect
from .._params import EFFECT_NAMES
from ._signals import Signals

__all__ = ["BUILTIN_EFFECTS"]


# --- helpers shared by the built-in effects -------------------------------------------------


def _directions(x):
    """Thrust direction factors of f8, f9, f10 (eqs 7-9), without ``beta1``."""
    s4, c4 = jnp.sin(x[3]), jnp.cos(x[3])
    s5, c5 = jnp.sin(x[4]), jnp.cos(x[4])
    s6, c6 = jnp.sin(x[5]), jnp.cos(x[5])
    return jnp.stack([s4 * s6 + c4 * c6 * s5, c4 * s6 - c6 * s4 * s5, c5 * c6])


def _get(coefs, term, eq):
    return coefs.get((term, eq), (np.nan, np.nan))


def _combine(values):
    """Inverse-variance mean of ``[(value, std), ...]`` (ignores NaN)."""
    vals = [(v, s) for v, s in values if np.isfinite(v) and np.isfinite(s) and s > 0]
    if not vals:
        vals = [(v, s) for v, s in values if np.isfinite(v)]
        if not vals:
            return np.nan, np.nan
        return float(np.mean([v for v, _ in vals])), np.nan
    w = np.array([1.0 / s**2 for _, s in vals])
    v = np.array([v for v, _ in vals])
    return float(np.sum(w * v) / np.sum(w)), float(1.0 / np.sqrt(np.sum(w)))


# --- linear and quadratic drag ---------------------------------------------------------------


def _linear_drag_terms(x, beta, aux):
    return x[6:9]


def _linear_drag_read(coefs, nominal, setting):
    out = {}
    for i, (term, eq) in enumerate((("x7", 7), ("x8", 8), ("x9", 9))):
        v, s = _get(coefs, term, eq)
        out[f"k_{'xyz'[i]}"] = (-v, s, "1/s")
    return out


def _quadratic_drag_terms(x, beta, aux):
    v = x[6:9]
    return -jnp.abs(v) * v


def _quadratic_drag_read(coefs, nominal, setting):
    out = {}
    for i, (term, eq) in enumerate((("-|x7| x7", 7), ("-|x8| x8", 8), ("-|x9| x9", 9))):
        v, s = _get(coefs, term, eq)
        out[f"c_{'xyz'[i]}"] = (v, s, "1/m")
    return out


# --- rotor gyroscopic effect -----------------------------------------------------------------


def _omega_aux(sig: Signals, setting):
    u = sig.u
    return (u[:, 0] - u[:, 1] + u[:, 2] - u[:, 3])[:, None]


def _gyro_terms(x, beta, aux):
    return jnp.stack([x[10] * aux[0], x[9] * aux[0]])


def _gyro_read(coefs, nominal, setting):
    ixx, iyy, _ = nominal.inertia
    v10, s10 = _get(coefs, "x11 Omega", 10)
    v11, s11 = _get(coefs, "x10 Omega", 11)
    jr = _combine([(-v10 * ixx, s10 * ixx), (v11 * iyy, s11 * iyy)])
    return {"J_r": (jr[0], jr[1], "kg m^2")}


# --- ground effect ---------------------------------------------------------------------------


def _ground_aux(sig: Signals, setting):
    # The rotor radius travels as a held signal so that the factor itself is computed from
    # the state inside the terms (exact at both ends of an integral row and in a simulation).
    return np.full((sig.x.shape[0], 1), float(sig.rotor_radius))


def _ground_terms(x, beta, aux):
    radius = aux[0]
    h = jnp.maximum(-x[2], 0.5 * radius)
    gain = 1.0 / (1.0 - (radius / (4.0 * h)) ** 2) - 1.0
    return beta[0] * _directions(x) * gain


def _ground_read(coefs, nominal, setting):
    m = nominal.mass
    vals = []
    for term, eq, sign in (("b1 f8dir (G-1)", 7, 1), ("b1 f9dir (G-1)", 8, -1)):
        v, s = _get(coefs, term, eq)
        vals.append((sign * v * m, s * m))
    v9, s9 = _get(coefs, "b1 cos(x5) cos(x6) (G-1)", 9)
    vals.append((v9 * m, s9 * m))
    ge = _combine(vals)
    return {"g_e": (ge[0], ge[1], "(1 = Cheeseman-Bennett)")}


# --- motor lag -------------------------------------------------------------------------------


#: From this many samples the lag's recursion runs in ``scipy.signal.lfilter`` (one pass in C
#: on the raw commands: a one-hour log's lag at a slow time constant takes 12 scan passes,
#: 0.1 s, for each of the hundred time constants a search visits).
_LFILTER_ROWS = 50_000


def _uniform_lag(d: np.ndarray, a: float) -> np.ndarray:
    """``y_0 = 0, y_k = a y_{k-1} + (1 - a) d_{k-1}`` along axis 0, for ``0 <= a < 1``.

    The same numbers as ``scipy.signal.lfilter([0, 1 - a], [1, -a], d, axis=0)`` (tested), by
    a log-depth scan: after the pass with shift ``s`` each row holds the last ``2 s`` terms of
    the sum ``sum_j a^j b_{k-j}``. Every weight is a power of ``a`` in ``[0, 1)``, so nothing
    grows. (Not ``lfilter``: ``scipy.signal`` costs about 0.7 s to import, on every
    ``sindyjax discover`` run, for this one recursion.)
    """
    y = np.zeros_like(d, dtype=float)
    y[1:] = (1.0 - a) * d[:-1]
    shift, power = 1, a
    # The terms not yet summed weigh at most ``power`` times the largest |d| in all: below
    # 1e-17 they are under the round-off of the sum, and the passes stop (a long log at a fast
    # lag needs 8 passes, not log2 of its length).
    while shift < y.shape[0] and power > 1e-17:
        y[shift:] += power * y[:-shift]  # the right side is evaluated first: old values
        shift, power = 2 * shift, power * power
    return y


def _lag_filter(cmd: np.ndarray, t: np.ndarray, tau: float, start=None) -> np.ndarray:
    """Produced signal at each sample for a first-order lag of the held command.

    At sample ``k`` the produced value has followed the command held on ``[t_{k-1}, t_k)``:
    ``w_k = a_k w_{k-1} + (1 - a_k) cmd_{k-1}``, ``a_k = exp(-(t_k - t_{k-1}) / tau)``,
    started at ``w_0 = start`` (default ``cmd_0``; the held command on the first interval is
    then ``start`` too).
    """
    h = np.diff(t)
    c0 = np.asarray(cmd[0] if start is None else start, float)
    if np.allclose(h, h[0], rtol=1e-9, atol=0):
        a = float(np.exp(-h[0] / tau))
        if cmd.shape[0] >= _LFILTER_ROWS:
            from scipy.signal import lfilter  # a long log: its import is paid many times over

            # w_0 = w_1 = c0, and from w_2 on the recursion on the raw commands, started
            # from w_1 (no shifted copy of the log).
            out = np.empty(cmd.shape, float)
            out[:2] = c0
            zi = (a * c0).reshape((1,) + cmd.shape[1:])
            out[2:] = lfilter([1.0 - a], [1.0, -a], cmd[1:-1], axis=0, zi=zi)[0]
            return out
        d = cmd - c0
        d[0] = 0.0
        return c0 + _uniform_lag(d, a)
    cmd = cmd.copy()
    cmd[0] = c0
    out = np.empty_like(cmd, dtype=float)
    out[0] = c0
    a = np.exp(-h / tau)
    for k in range(1, cmd.shape[0]):
        out[k] = a[k - 1] * out[k - 1] + (1.0 - a[k - 1]) * cmd[k - 1]
    return out


def _lag_aux(sig: Signals, tau):
    tau = float(tau)
    if sig.u is not None:
        # Rotor speeds lag; beta is quadratic in them. The mixer is read off the log itself
        # (beta = M u^2 holds exactly for commanded values), so no vehicle constant is assumed.
        mix, start = _mixer(sig)
        w = _lag_filter(sig.u, sig.t, tau, start=start)
        if sig.interval_average:
            e1, e2 = _decay_means(sig.t, tau)
            d = w - sig.u
            produced = (sig.u**2 + 2 * sig.u * d * e1[:, None] + d**2 * e2[:, None]) @ mix
        else:
            produced = (w**2) @ mix
    else:
        produced = _lag_filter(sig.beta, sig.t, tau, start=np.median(sig.beta, axis=0))
        if sig.interval_average:
            e1, _ = _decay_means(sig.t, tau)
            produced = sig.beta + (produced - sig.beta) * e1[:, None]
    return produced - sig.beta


_MIXERS: dict[int, tuple] = {}


def _mixer(sig: Signals) -> tuple[np.ndarray, np.ndarray]:
    """The mixer ``M`` of ``beta = u^2 M`` read off the log (least squares) and the median
    rotor speeds, computed once per logged signals: a setting search asks at every time
    constant."""
    hit = _MIXERS.get(id(sig.u))
    if hit is not None and hit[0]() is sig.u and hit[1]() is sig.beta:
        return hit[2]
    mix, *_ = np.linalg.lstsq(sig.u**2, sig.beta, rcond=None)
    _MIXERS.clear()
    out = (mix, np.median(sig.u, axis=0))
    _MIXERS[id(sig.u)] = (weakref.ref(sig.u), weakref.ref(sig.beta), out)
    return out


def _decay_means(t, tau):
    """Means of ``exp(-s/tau)`` and ``exp(-2s/tau)`` over each sample interval (last repeated)."""
    h = np.diff(t)
    h = np.concatenate([h, h[-1:]])
    e1 = tau / h * (1.0 - np.exp(-h / tau))
    e2 = tau / (2 * h) * (1.0 - np.exp(-2 * h / tau))
    return e1, e2


def _lag_terms(x, beta, aux):
    d = _directions(x)
    return jnp.stack(
        [
            aux[0] * d[0],
            aux[0] * d[1],
            aux[0] * d[2],
            aux[1],
            aux[2],
            aux[3],
        ]
    )


def _lag_read(coefs, nominal, setting):
    # Each coefficient should equal the nominal input gain (1/m, -1/m, 1/m, 1/I): its ratio is
    # the fraction of the lag the profiled time constant explains.
    m = nominal.mass
    ixx, iyy, izz = nominal.inertia
    gains = {
        ("db1 f8dir", 7): 1 / m,
        ("db1 f9dir", 8): -1 / m,
        ("db1 cos(x5) cos(x6)", 9): 1 / m,
        ("db2", 10): 1 / ixx,
        ("db3", 11): 1 / iyy,
        ("db4", 12): 1 / izz,
    }
    ratios = []
    for key, g in gains.items():
        v, s = _get(coefs, *key)
        ratios.append((v / g, s / abs(g)))
    frac = _combine(ratios)
    return {
        "tau": (1e3 * float(setting), np.nan, "ms"),
        "gain_ratio": (frac[0], frac[1], "(1 = lag of the whole input)"),
    }


#: Seeds of the lag's continuous profile search, log-spaced over its search range.
_LAG_BOUNDS = (2e-4, 0.5)
_LAG_GRID = tuple(float(v) for v in np.geomspace(*_LAG_BOUNDS, 25))


# --- torque bias and constant force ----------------------------------------------------------


def _one(x, beta, aux):
    return jnp.ones((1,), x.dtype)


def _torque_read(coefs, nominal, setting):
    out = {}
    for i, eq in enumerate((10, 11, 12)):
        v, s = _get(coefs, "1", eq)
        inertia = nominal.inertia[i]
        out[f"tau_{'xyz'[i]}"] = (v * inertia, s * inertia, "N m")
    return out


def _ratio(num, den):
    """``num / den`` of two ``(value, std)`` readings, with the first-order std."""
    (a, sa), (b, sb) = num, den
    if not (np.isfinite(a) and np.isfinite(b)) or b == 0:
        return np.nan, np.nan
    r = a / b
    sa = sa if np.isfinite(sa) else 0.0
    sb = sb if np.isfinite(sb) else 0.0
    return float(r), float(abs(r) * np.hypot(sa / a if a else 0.0, sb / b) if a else sa / abs(b))


def _force_read(coefs, nominal, setting, *, others):
    m = nominal.mass
    out = {}
    for i, eq in enumerate((7, 8)):
        v, s = _get(coefs, "1", eq)
        out[f"F_{'xy'[i]}"] = (v * m, s * m, "N")
        if "linear_drag" in others:
            # a = k (w - v): the force per unit mass over the drag rate is the wind.
            k, sk, _ = others["linear_drag"][f"k_{'xy'[i]}"]
            out[f"w_{'xy'[i]} (if wind on linear drag)"] = (*_ratio((v, s), (k, sk)), "m/s")
    return out


# --- wind through the rotor drag ---------------------------------------------------------------


def _wind_terms(x, beta, aux):
    # k sum(u) (w - n (n . w)) per unit of k w_x / m and k w_y / m: sum(u) (e_x - n n_x), ...
    n = _directions(x) * jnp.array([1.0, -1.0, 1.0])
    ex = jnp.array([1.0, 0.0, 0.0]) - n * n[0]
    ey = jnp.array([0.0, 1.0, 0.0]) - n * n[1]
    return aux[0] * jnp.concatenate([ex, ey])


_WIND_NAMES = tuple(f"sum(u) e_{a},perp [{c}]" for a in "xy" for c in "xyz")


def _wind_read(coefs, nominal, setting, *, others):
    # Each of eqs 7-9 reads the same k w / m (the rotor plane spreads the wind's force over
    # the three axes); their inverse-variance mean, times the mass, is k w in kg m/(s rad).
    m = nominal.mass
    out = {}
    for a in "xy":
        kw = _combine(
            [
                _get(coefs, f"sum(u) e_{a},perp [{c}]", eq)
                for c, eq in zip("xyz", (7, 8, 9), strict=True)
            ]
        )
        out[f"k_rd w_{a}"] = (kw[0] * m, kw[1] * m, "kg m/(s rad)")
    if "rotor_drag" in others:
        k = others["rotor_drag"]["k_rd"][:2]
        for a in "xy":
            out[f"w_{a}"] = (*_ratio(out[f"k_rd w_{a}"][:2], k), "m/s")
        wx, wy = out["w_x"][0], out["w_y"][0]
        speed = float(np.hypot(wx, wy))
        s_speed = (
            float(np.hypot(wx * out["w_x"][1], wy * out["w_y"][1]) / speed) if speed > 0 else np.nan
        )
        out["|w|"] = (speed, s_speed, "m/s")
    return out


# --- rotor drag, rate damping, Euler kinematics --------------------------------------------


def _sum_speed_aux(sig: Signals, setting):
    return np.sum(sig.u, axis=1)[:, None]


def _rotor_drag_terms(x, beta, aux):
    # Velocity in the rotor plane (thrust-axis component removed), times the summed speeds.
    v = x[6:9]
    n = _directions(x) * jnp.array([1.0, -1.0, 1.0])
    return -aux[0] * (v - n * (n @ v))


def _rotor_drag_read(coefs, nominal, setting):
    m = nominal.mass
    vals = []
    for i, eq in enumerate((7, 8, 9)):
        v, s = _get(coefs, _ROTOR_DRAG_NAMES[i], eq)
        vals.append((v * m, s * m))
    k = _combine(vals)
    return {"k_rd": (k[0], k[1], "kg/rad")}


_ROTOR_DRAG_NAMES = ("-sum(u) v_perp,x", "-sum(u) v_perp,y", "-sum(u) v_perp,z")


def _rate_damping_terms(x, beta, aux):
    return x[9:12]


def _rate_damping_read(coefs, nominal, setting):
    out = {}
    for i, (term, eq) in enumerate((("x10", 10), ("x11", 11), ("x12", 12))):
        v, s = _get(coefs, term, eq)
        out[f"d_{'pqr'[i]}"] = (-v, s, "1/s")
    return out


def _euler_terms(x, beta, aux):
    # Exact ZYX kinematics minus the paper's small-angle eqs 4-6 (psi' = r, theta' = q,
    # phi' = p).
    s6, c6 = jnp.sin(x[5]), jnp.cos(x[5])
    q, r = x[10], x[11]
    w = q * s6 + r * c6
    return jnp.stack([w / jnp.cos(x[4]) - r, q * c6 - r * s6 - q, w * jnp.tan(x[4])])


_EULER_NAMES = ("(q s6 + r c6)/c5 - r", "q c6 - r s6 - q", "(q s6 + r c6) tan(x5)")


def _euler_read(coefs, nominal, setting):
    vals = [_get(coefs, _EULER_NAMES[i], eq) for i, eq in enumerate((4, 5, 6))]
    e = _combine(vals)
    return {"e": (e[0], e[1], "(1 = exact Euler kinematics)")}


def _near_ground(sig: Signals):
    """Ground effect is testable only where the vehicle flew within 3 rotor radii of z = 0."""
    h = -np.asarray(sig.x)[:, 2]
    share = float(np.mean(h < 3.0 * sig.rotor_radius))
    if share < 0.02:
        return (
            f"the flight spent {100 * share:.1f}% of its time within 3 rotor radii "
            f"({3 * sig.rotor_radius:.3g} m) of the ground; at least 2% is needed"
        )
    return None


def _range(name, *quantities):
    lo, hi = EFFECT_NAMES[name]["range"]
    return {q: (float(lo), float(hi)) for q in quantities}


linear_drag = Effect(
    name="linear_drag",
    term_names=("x7", "x8", "x9"),
    equations=((7,), (8,), (9,)),
    terms=_linear_drag_terms,
    description="linear drag -k v on the inertial velocities (eqs 7-9)",
    interpret=_linear_drag_read,
    plausible=_range("linear_drag", "k_x", "k_y", "k_z"),
)

quadratic_drag = Effect(
    name="quadratic_drag",
    term_names=("-|x7| x7", "-|x8| x8", "-|x9| x9"),
    equations=((7,), (8,), (9,)),
    terms=_quadratic_drag_terms,
    description="quadratic drag -c |v| v on the inertial velocities (eqs 7-9)",
    interpret=_quadratic_drag_read,
    plausible=_range("quadratic_drag", "c_x", "c_y", "c_z"),
)

rotor_drag = Effect(
    name="rotor_drag",
    term_names=_ROTOR_DRAG_NAMES,
    equations=((7,), (8,), (9,)),
    terms=_rotor_drag_terms,
    n_aux=1,
    aux=_sum_speed_aux,
    needs_rotor_speeds=True,
    description=(
        "rotor (induced) drag: force -k sum(u) v_perp in the rotor plane, linear in the rotor "
        "speeds (Martin & Salaun, ICRA 2010; Faessler et al., RA-L 2018)"
    ),
    interpret=_rotor_drag_read,
    plausible=_range("rotor_drag", "k_rd"),
)

rate_damping = Effect(
    name="rate_damping",
    term_names=("x10", "x11", "x12"),
    equations=((10,), (11,), (12,)),
    terms=_rate_damping_terms,
    description=(
        "aerodynamic damping moments -d p, -d q, -d r on the body rates (eqs 10-12; blade "
        "flapping, Mahony, Kumar & Corke, IEEE RAM 2012)"
    ),
    interpret=_rate_damping_read,
    plausible=_range("rate_damping", "d_p", "d_q", "d_r"),
)

euler_kinematics = Effect(
    name="euler_kinematics",
    term_names=_EULER_NAMES,
    equations=((4,), (5,), (6,)),
    terms=_euler_terms,
    description=(
        "exact ZYX Euler-angle kinematics instead of the small-angle eqs 4-6 (a model-structure "
        "discrepancy every real log has; Stevens & Lewis, Aircraft Control and Simulation)"
    ),
    interpret=_euler_read,
    plausible={"e": (0.5, 1.5)},
)

rotor_gyroscopic = Effect(
    name="rotor_gyroscopic",
    term_names=("x11 Omega", "x10 Omega"),
    equations=((10,), (11,)),
    terms=_gyro_terms,
    n_aux=1,
    aux=_omega_aux,
    needs_rotor_speeds=True,
    description="rotor gyroscopic torque q Omega, p Omega, Omega = u1 - u2 + u3 - u4 (eq 22)",
    interpret=_gyro_read,
    plausible=_range("rotor_gyroscopic", "J_r"),
)

ground_effect = Effect(
    name="ground_effect",
    term_names=("b1 f8dir (G-1)", "b1 f9dir (G-1)", "b1 cos(x5) cos(x6) (G-1)"),
    equations=((7,), (8,), (9,)),
    terms=_ground_terms,
    n_aux=1,
    aux=_ground_aux,
    description="thrust gain near the ground, G = 1/(1 - (R/4h)^2), h = max(-x3, R/2)",
    interpret=_ground_read,
    plausible=_range("ground_effect", "g_e"),
    applicable=_near_ground,
)

motor_lag = Effect(
    name="motor_lag",
    term_names=(
        "db1 f8dir",
        "db1 f9dir",
        "db1 cos(x5) cos(x6)",
        "db2",
        "db3",
        "db4",
    ),
    equations=((7,), (8,), (9,), (10,), (11,), (12,)),
    terms=_lag_terms,
    n_aux=4,
    aux=_lag_aux,
    settings=_LAG_GRID,
    setting_bounds=_LAG_BOUNDS,
    setting_name="tau [s]",
    description="first-order lag tau between commanded and produced inputs (profiled)",
    interpret=_lag_read,
    plausible={"gain_ratio": (0.7, 1.3)},
)

torque_bias = Effect(
    name="torque_bias",
    term_names=("1",),
    equations=((10, 11, 12),),
    terms=_one,
    description="constant body torques (centre-of-mass offset) in eqs 10-12",
    interpret=_torque_read,
)

constant_force = Effect(
    name="constant_force",
    term_names=("1",),
    equations=((7, 8),),
    terms=_one,
    description=(
        "constant horizontal force (a steady wind on a linear drag, a tether) in eqs 7-8; its z "
        "part is not separable from gravity, which the nominal refit already estimates"
    ),
    interpret=_force_read,
    uses=("linear_drag",),
)

wind = Effect(
    name="wind",
    term_names=_WIND_NAMES,
    equations=((7,), (8,), (9,), (7,), (8,), (9,)),
    terms=_wind_terms,
    n_aux=1,
    aux=_sum_speed_aux,
    needs_rotor_speeds=True,
    description=(
        "steady horizontal wind w seen through the rotor drag on the airspeed: force "
        "k sum(u) (w - n (n . w)) in the rotor plane; read as w with rotor_drag in the model"
    ),
    interpret=_wind_read,
    plausible=_range("wind", "w_x", "w_y"),
    uses=("rotor_drag",),
)

#: The built-in catalogue, in report order.
BUILTIN_EFFECTS = (
    linear_drag,
    quadratic_drag,
    rotor_drag,
    rate_damping,
    euler_kinematics,
    rotor_gyroscopic,
    ground_effect,
    motor_lag,
    torque_bias,
    constant_force,
    wind,
)
