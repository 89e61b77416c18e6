"""The catalogue of named physical effects and its registry.

An :class:`Effect` is a small library of candidate terms, each allowed in a few of the paper's
equations (1-based, x1'..x12'), plus an optional per-flight preprocessing (``aux``) for terms
that need the time history (a filtered input) or the rotor speeds, an optional profile grid of
one nonlinear setting (the motor time constant), and a physical reading of the fitted
coefficients. Built-in effects mirror :class:`sindyjax.quadcopter.Effects`; register your own
with :func:`register_effect`::

    import jax.numpy as jnp
    import sindyjax as sj

    sj.discrepancy.register_effect(sj.discrepancy.Effect(
        name="vertical_linear_drag",
        term_names=("x9",),
        equations=((9,),),
        terms=lambda x, beta, aux: x[8:9],
        description="drag on the vertical velocity only",
    ))

Term functions are pointwise: ``terms(x (12,), beta (4,), aux (n_aux,)) -> (k,)`` written
with ``jax.numpy``; everything that depends on the time history goes into ``aux``, computed
once per flight by ``aux(signals, setting) -> (m, n_aux)`` (NumPy) and held between samples
like the inputs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np
from scipy.signal import lfilter

__all__ = [
    "Effect",
    "Signals",
    "Nominal",
    "register_effect",
    "unregister_effect",
    "get_effect",
    "catalogue",
    "BUILTIN_EFFECTS",
]


@dataclasses.dataclass(frozen=True)
class Signals:
    """The logged signals an effect's ``aux`` preprocessing may use (NumPy arrays).

    Attributes:
        t: sample times ``(m,)`` in s.
        x: states ``(m, 12)``.
        beta: commanded inputs ``(m, 4)``.
        u: commanded rotor speeds ``(m, 4)`` in rad/s, or ``None``.
        rotor_radius: rotor radius in m (ground effect).
        interval_average: the regression rows are integrals over sample intervals (logs
            without derivatives), so held signals should be interval means, not sample values.
    """

    t: np.ndarray
    x: np.ndarray
    beta: np.ndarray
    u: np.ndarray | None
    rotor_radius: float
    interval_average: bool = False
    for_simulation: bool = False


@dataclasses.dataclass(frozen=True)
class Nominal:
    """Vehicle constants read off the refitted nominal model (for physical readings).

    Attributes:
        mass: ``1 / Xi(f10, eq 9)`` in kg.
        inertia: ``(I_xx, I_yy, I_zz)`` = ``1 / Xi(f11, 10), 1 / Xi(f13, 11), 1 / Xi(f15, 12)``.
        gravity: ``Xi(f1, eq 9)`` in m/s^2.
    """

    mass: float
    inertia: tuple[float, float, float]
    gravity: float


@dataclasses.dataclass(frozen=True, eq=False)
class Effect:
    """A named physical effect: candidate terms and the equations they may enter.

    Attributes:
        name: catalogue name (unique in the registry).
        term_names: printable name of each candidate term.
        equations: for each term, the 1-based equations (x1'..x12') it may enter.
        terms: pointwise ``terms(x (12,), beta (4,), aux (n_aux,)) -> (k,)`` in ``jax.numpy``.
        n_aux: number of auxiliary held signals the terms read.
        aux: ``aux(signals: Signals, setting) -> (m, n_aux)`` NumPy preprocessing, or ``None``.
        settings: profile grid of a nonlinear setting (e.g. a time constant); each value is
            tried and the best (smallest residual) is kept. ``(None,)`` when there is none.
        setting_name: what the setting is, with its unit (for the report).
        needs_rotor_speeds: the terms need logged rotor speeds ``u``; without them the effect
            is reported as not testable.
        description: one line of physics.
        interpret: ``interpret(coefs, nominal, setting) -> {quantity: (value, std, unit)}``
            where ``coefs[(term_name, equation)] = (value, std)``; ``None`` for no reading.
    """

    name: str
    term_names: tuple[str, ...]
    equations: tuple[tuple[int, ...], ...]
    terms: Callable
    n_aux: int = 0
    aux: Callable | None = None
    settings: tuple = (None,)
    setting_name: str = ""
    needs_rotor_speeds: bool = False
    description: str = ""
    interpret: Callable | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"effect name must be an identifier-like string; got {self.name!r}.")
        object.__setattr__(self, "term_names", tuple(self.term_names))
        eqs = tuple(tuple(int(e) for e in ((q,) if np.isscalar(q) else q)) for q in self.equations)
        object.__setattr__(self, "equations", eqs)
        object.__setattr__(self, "settings", tuple(self.settings) or (None,))
        if len(self.term_names) == 0:
            raise ValueError(f"effect {self.name!r} needs at least one term.")
        if len(eqs) != len(self.term_names):
            raise ValueError(
                f"effect {self.name!r}: {len(self.term_names)} term names but {len(eqs)} "
                "equation lists; give one tuple of 1-based equations per term."
            )
        for q in eqs:
            if not q or any(e < 1 or e > 12 for e in q):
                raise ValueError(
                    f"effect {self.name!r}: equations must be non-empty lists of 1-based "
                    f"equation numbers in 1..12; got {q}."
                )
        if self.n_aux and self.aux is None:
            raise ValueError(f"effect {self.name!r}: n_aux = {self.n_aux} but no aux function.")
        if not callable(self.terms):
            raise ValueError(f"effect {self.name!r}: terms must be callable.")

    @property
    def effect_equations(self) -> tuple[int, ...]:
        """All equations the effect may enter (sorted, 1-based)."""
        return tuple(sorted({e for q in self.equations for e in q}))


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


def _lag_filter(cmd: np.ndarray, t: np.ndarray, tau: float, start=None) -> np.ndarray:
    """Produced signal at each sample for a first-order lag of the held command.

    At sample ``k`` the produced value has followed the command held on ``[t_{k-1}, t_k)``:
    ``w_k = a_k w_{k-1} + (1 - a_k) cmd_{k-1}``, ``a_k = exp(-(t_k - t_{k-1}) / tau)``,
    started at ``w_0 = start`` (default ``cmd_0``).
    """
    h = np.diff(t)
    if start is not None:
        cmd0 = cmd[0].copy()
        cmd = cmd.copy()
        cmd[0] = start
        out = _lag_filter(cmd, t, tau)
        del cmd0
        return out
    c0 = cmd[0]
    if np.allclose(h, h[0], rtol=1e-9, atol=0):
        a = float(np.exp(-h[0] / tau))
        return c0 + lfilter([0.0, 1.0 - a], [1.0, -a], cmd - c0, axis=0)
    out = np.empty_like(cmd)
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
        mix, *_ = np.linalg.lstsq(sig.u**2, sig.beta, rcond=None)
        w = _lag_filter(sig.u, sig.t, tau, start=np.median(sig.u, axis=0))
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


_LAG_GRID = tuple(float(v) for v in np.geomspace(0.0005, 0.16, 21))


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


def _force_read(coefs, nominal, setting):
    m = nominal.mass
    out = {}
    for i, eq in enumerate((7, 8)):
        v, s = _get(coefs, "1", eq)
        out[f"F_{'xy'[i]}"] = (v * m, s * m, "N")
    return out


linear_drag = Effect(
    name="linear_drag",
    term_names=("x7", "x8", "x9"),
    equations=((7,), (8,), (9,)),
    terms=_linear_drag_terms,
    description="linear drag -k v on the inertial velocities (eqs 7-9)",
    interpret=_linear_drag_read,
)

quadratic_drag = Effect(
    name="quadratic_drag",
    term_names=("-|x7| x7", "-|x8| x8", "-|x9| x9"),
    equations=((7,), (8,), (9,)),
    terms=_quadratic_drag_terms,
    description="quadratic drag -c |v| v on the inertial velocities (eqs 7-9)",
    interpret=_quadratic_drag_read,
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
    setting_name="tau [s]",
    description="first-order lag tau between commanded and produced inputs (profiled)",
    interpret=_lag_read,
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
        "constant horizontal force (steady wind) in eqs 7-8; its z part is not separable "
        "from gravity, which the nominal refit already estimates"
    ),
    interpret=_force_read,
)

#: The built-in catalogue, in report order.
BUILTIN_EFFECTS = (
    linear_drag,
    quadratic_drag,
    rotor_gyroscopic,
    ground_effect,
    motor_lag,
    torque_bias,
    constant_force,
)

_REGISTRY: dict[str, Effect] = {e.name: e for e in BUILTIN_EFFECTS}


def register_effect(effect: Effect, *, replace: bool = False) -> Effect:
    """Add an effect to the catalogue used by :func:`sindyjax.discover` by default.

    Args:
        effect: the :class:`Effect`.
        replace: allow replacing an effect of the same name.

    Returns:
        The effect (so this can be used as ``my = register_effect(Effect(...))``).

    Raises:
        ValueError: if it is not an :class:`Effect` or the name is taken and ``replace`` is
            false.
    """
    if not isinstance(effect, Effect):
        raise ValueError(f"register_effect expects an Effect; got {type(effect).__name__}.")
    if effect.name in _REGISTRY and not replace:
        raise ValueError(
            f"an effect named {effect.name!r} is already registered; pass replace=True or "
            "choose another name."
        )
    _REGISTRY[effect.name] = effect
    return effect


def unregister_effect(name: str) -> None:
    """Remove a registered effect by name (built-ins included)."""
    if name not in _REGISTRY:
        raise ValueError(f"no effect named {name!r}; registered: {sorted(_REGISTRY)}.")
    del _REGISTRY[name]


def get_effect(name: str | Effect) -> Effect:
    """The registered effect called ``name`` (an :class:`Effect` is returned as is)."""
    if isinstance(name, Effect):
        return name
    if name not in _REGISTRY:
        raise ValueError(f"unknown effect {name!r}; registered effects: {sorted(_REGISTRY)}.")
    return _REGISTRY[name]


def catalogue() -> tuple[Effect, ...]:
    """The registered effects, built-ins first, then user effects in registration order."""
    return tuple(_REGISTRY.values())
