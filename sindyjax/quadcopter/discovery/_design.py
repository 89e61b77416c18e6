"""Experiment design: the next flight that answers what a discovery report left open.

A report's open questions are turned into information targets on the regression that
:func:`~sindyjax.discover` itself runs (:func:`open_questions`):

* ``ground_effect`` **not testable** (the flight stayed far from the ground): the information
  on the ground-effect gain ``g_e`` (its columns in eqs 7-9, given the rest of the model and a
  constant force, its alternative at a single height), and the share of the explained signal
  in eqs 7-9 that a Cheeseman-Bennett ground effect would carry (``discover`` names an effect
  only with 10% of its equations' held-out improvement);
* two effects **not separable** (e.g. the named rotor drag and a linear drag): the expected
  Wald statistic of the named effect once the alternative is in the model, at its reading;
* **mass not identified** (``thrust/mass`` and ``g`` traded off in eq 9): the information on
  ``1/m`` given gravity and the rest; likewise an inertia that is not identified.

Information is the inverse of the OLS covariance with the sandwich of the first flight's
residual autocovariance (what ``discover``'s HAC errors estimate): integral rows of noisy
states have differenced-white residuals, which measure slow columns far better than a
white-noise formula says.

A plan is a list of waypoints held for equal times, tracked by the vehicle's own position
controller, which is not ours: it is modelled as a speed- and acceleration-limited,
critically damped approach to the held waypoint with a settling time from a range
(:data:`SETTLE`), tracked by a stiff attitude loop on the rigid body with the report's mass,
inertia and gravity (exact Euler kinematics, the named drag and damping). The closed loop is
integrated by RK4 in a scan, and the criterion (per question, the log of its information
against the target that answers it with a margin: steep below, shallow above, so every
question is answered before one is polished; a soft minimum over the settling times) is
maximised over the waypoints by gradient ascent (optax Adam, reverse mode through the
simulation) from the best of structured and random first guesses. The box, the clearance and
the heading range hold by construction; speed, tilt, thrust and a slow descent near the
ground enter as penalties and are checked on every predicted flight.

The predicted statistics of the final plan come from ``discover``'s own rows
(:class:`._rows.FlightRows`) on the predicted flights at the logged sample period, for every
settling time, with the first flight's residual autocovariance and, for the ground effect's
share, the named effects' signal that the vehicle's own disturbances put in the first flight.
They are predictions of the model in the loop: a vehicle whose loop floats above a low
waypoint, or a noisier flight, does worse.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from ...data import Flight
from ...discrepancy import call_terms
from ...discrepancy._stats import chi2_sf
from .._library import _paper_features, paper_mask
from ._catalogue import get_effect
from ._plan import ExperimentPlan
from ._rows import FlightRows, as_flights, flight_rows, joined_flight

__all__ = ["design_experiment", "open_questions", "Question", "SETTLE"]

#: Settling times (s) of the vehicle's own position controller that a plan is designed for.
SETTLE = (1.0, 2.5, 4.0)
#: Columns (0-based) of 1/m in eq 9 and of 1/I_xx, 1/I_yy, 1/I_zz in eqs 10-12.
_INV_MASS = 9
_INV_INERTIA = (10, 12, 14)
#: Effects whose auxiliary signals the design model can form from its own inputs.
_AUX = {"ground_effect": "radius", "rotor_drag": "speed", "wind": "speed"}


@dataclasses.dataclass(frozen=True)
class Question:
    """One open question of a report, as an information target.

    Attributes:
        kind: ``"ground_effect"``, ``"separate"``, ``"mass"`` or ``"inertia"``.
        text: what answering it means, in words.
        spec: extra effects (name -> setting) the target needs in the model.
        targets: ``{equation (0-based): [labels]}`` of the columns to learn.
        weights: per equation, a separation's named-effect coefficients (its expected Wald),
            or the ground question's ``(label, coefficient)`` of the named effects' fit there.
        axis: the inertia axis (0-2) of an ``"inertia"`` question.
    """

    kind: str
    text: str
    spec: dict
    targets: dict
    weights: dict = dataclasses.field(default_factory=dict)
    axis: int = 0


def _load_report(report) -> dict:
    from ._report import DiscoveryReport

    if isinstance(report, DiscoveryReport):
        return report.to_dict()
    if isinstance(report, (str, os.PathLike)):
        try:
            with open(report) as fh:
                report = json.load(fh)
        except FileNotFoundError:
            raise ValueError(
                f"report {os.fspath(report)!r} not found; write one with "
                "`sindyjax discover --data FLIGHT --json REPORT.json`."
            ) from None
        except json.JSONDecodeError as err:
            raise ValueError(f"report {os.fspath(report)!r} is not JSON ({err}).") from None
    if not isinstance(report, dict):
        raise ValueError(
            "report must be a DiscoveryReport, its to_dict() or the path of `sindyjax discover "
            f"--json` output; got {type(report).__name__}."
        )
    missing = [
        k for k in ("physical", "not_testable", "identifiability", "effects") if k not in report
    ]
    if missing or "mass" not in report.get("physical", {}):
        raise ValueError(
            "report is not a quadcopter discovery report (no "
            + ", ".join(missing or ["physical.mass"])
            + "); use the JSON of `sindyjax discover --json`."
        )
    return report


def _named(report: dict) -> dict:
    """The report's named effects as ``{name: setting}``."""
    spec = {}
    for e in report["effects"]:
        effect = _effect(e["name"])
        spec[e["name"]] = e["setting"] if e.get("setting") is not None else effect.settings[0]
    return spec


def _effect(name: str):
    try:
        return get_effect(name)
    except (KeyError, ValueError):
        raise ValueError(
            f"the report names effect {name!r}, which is not in the catalogue; register it "
            "with sindyjax.register_effect before designing."
        ) from None


def _coefficients(report: dict, name: str) -> dict:
    """``{equation (0-based): coefficients in term order}`` of a named effect."""
    ev = next(e for e in report["effects"] if e["name"] == name)
    effect = _effect(name)
    out = {}
    for tn, eqs in zip(effect.term_names, effect.equations, strict=True):
        for eq in eqs:
            out.setdefault(eq - 1, []).append(float(ev["coefficients"].get(f"{tn} (eq {eq})", 0.0)))
    return out


def open_questions(report) -> tuple[tuple[Question, ...], tuple[dict, ...]]:
    """The open questions of a report a flight plan can answer, and the ones it cannot.

    Returns:
        ``(questions, unanswerable)``: :class:`Question` objects, and
        ``{"name", "reason"}`` of what no flight plan can settle (an effect that needs rotor
        speeds the log does not have, a pair whose columns the design model cannot form).
    """
    report = _load_report(report)
    named = _named(report)
    out, cannot = [], []
    for nt in report["not_testable"]:
        if nt["name"] == "ground_effect" and "rotor speeds" not in nt["reason"]:
            ge = _effect("ground_effect")
            targets = {j - 1: [("ground_effect", i)] for i, (j,) in enumerate(ge.equations)}
            fits = {}
            for name in named:
                for j, coefs in _coefficients(report, name).items():
                    if j in targets:
                        idx = [i for i, q in enumerate(_effect(name).equations) if j + 1 in q]
                        fits.setdefault(j, []).extend(
                            ((name, i), c) for i, c in zip(idx, coefs, strict=True)
                        )
            out.append(
                Question(
                    "ground_effect",
                    "ground_effect testable and its gain g_e measured",
                    # A constant force is the ground effect's alternative at one height: the
                    # plan must vary the height near the ground to tell them apart.
                    {
                        "ground_effect": ge.settings[0],
                        "constant_force": _effect("constant_force").settings[0],
                    },
                    targets,
                    fits,
                )
            )
        else:
            why = nt["reason"]
            if "rotor speeds" in why:
                why += "; log the rotor speeds: no flight plan makes it testable"
            cannot.append({"name": nt["name"], "reason": why})
    seen = set()
    mass_open = not report["physical"]["mass"].get("identified", True)
    for item in report["identifiability"]:
        if "effects" in item:
            e, g = item["effects"]
            if (e, g) in seen:
                continue
            seen.add((e, g))
            if all(n in _AUX or _effect(n).aux is None for n in (e, g)):
                eff_e = _effect(e)
                targets = {}
                for i, eqs in enumerate(eff_e.equations):
                    for eq in eqs:
                        if eq in item.get("equations", [item["equation"]]):
                            targets.setdefault(eq - 1, []).append((e, i))
                coefs = _coefficients(report, e)
                out.append(
                    Question(
                        "separate",
                        f"{e} separated from {g} (p < 0.001 once {g} is in the model)",
                        {g: _effect(g).settings[0]},
                        targets,
                        {j: coefs[j] for j in targets},
                    )
                )
            else:
                cannot.append(
                    {
                        "name": f"{e} / {g}",
                        "reason": "the design model cannot form their columns (a filtered "
                        "signal); fly a longer flight with thrust steps instead",
                    }
                )
        elif item["equation"] == 9 and set(item.get("columns", [])) == {0, _INV_MASS}:
            mass_open = True
    if mass_open:
        out.append(
            Question(
                "mass",
                "mass identified (thrust/mass and gravity apart)",
                {},
                {8: [("paper", _INV_MASS)]},
            )
        )
    for a, rec in enumerate(report["physical"].get("inertia", [])):
        if not rec.get("identified", True):
            out.append(
                Question(
                    "inertia",
                    f"I_{'xyz'[a]}{'xyz'[a]} identified",
                    {},
                    {9 + a: [("paper", _INV_INERTIA[a])]},
                    axis=a,
                )
            )
    return tuple(out), tuple(cannot)


# --- the design model: the vehicle's own loose position loop, our attitude loop, rigid body ---


@dataclasses.dataclass(frozen=True)
class _Vehicle:
    mass: float
    inertia: tuple[float, float, float]
    gravity: float
    drag: tuple[float, float, float]
    damping: tuple[float, float, float]
    k_thrust: float
    radius: float


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _controller(y, wp, v: _Vehicle, limits, settle):
    """The reference's derivative under the vehicle's position loop, and our body inputs.

    The vehicle's loop is a speed-limited, critically damped approach to the held waypoint:
    a desired velocity ``sat(w/4 (wp - r))`` (norm below ``max_speed``) followed by the
    reference velocity with rate ``w``, ``w = 11.6 / settle`` (2% settling of a small step in
    ``settle`` s). Ours tracks the reference with feed-forward of its acceleration.
    """
    x, ref, ref_v, psi_ref = y[:12], y[12:15], y[15:18], y[18]
    w = 11.6 / settle
    e = 0.25 * w * (wp[:3] - ref)
    vmax = limits["max_speed"]
    v_des = e / jnp.sqrt(1.0 + jnp.sum(e**2) / (0.8 * vmax) ** 2)
    ref_a = w * (v_des - ref_v)
    # What the vehicle can follow: below the tilt limit's horizontal acceleration.
    a_max = 0.6 * v.gravity * jnp.tan(limits["max_tilt"])
    ref_a = ref_a / jnp.sqrt(1.0 + jnp.sum(ref_a**2) / a_max**2)
    psi_dot = 0.5 * w * _wrap(wp[3] - psi_ref)
    a = ref_a + 6.0 * (ref - x[:3]) + 5.0 * (ref_v - x[6:9])
    psi, theta, phi = x[3], x[4], x[5]
    g, m = v.gravity, v.mass
    tilt = jnp.maximum(jnp.cos(theta) * jnp.cos(phi), 0.5)
    thrust = jnp.clip(m * (g - a[2]) / tilt, 0.1 * m * g, limits["max_thrust"] * m * g)
    c, s = jnp.cos(psi), jnp.sin(psi)
    mt = limits["max_tilt"]
    theta_d = mt * jnp.tanh(-(a[0] * c + a[1] * s) / g / mt)
    phi_d = mt * jnp.tanh((a[1] * c - a[0] * s) / g / mt)
    inertia = jnp.asarray(v.inertia)
    err = jnp.stack([phi_d - phi, theta_d - theta, 4.0 * _wrap(psi_ref - psi)])
    gains = jnp.asarray([100.0, 100.0, 4.0])
    torque = inertia * (gains * err - jnp.asarray([20.0, 20.0, 8.0]) * x[9:12])
    beta = jnp.concatenate([-thrust[None], torque])
    return jnp.concatenate([ref_v, ref_a, psi_dot[None]]), beta


def _rigid_body(x, beta, v: _Vehicle):
    """The rigid body with exact ZYX Euler kinematics, the named drag and rate damping
    (the paper's eqs 6-17 with ``euler_kinematics = 1``; lean, for fast gradients)."""
    psi, theta, phi = x[3], x[4], x[5]
    p, q, r = x[9], x[10], x[11]
    cph, sph, cth, sth = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    cps, sps = jnp.cos(psi), jnp.sin(psi)
    euler = jnp.stack(
        [(q * sph + r * cph) / cth, q * cph - r * sph, p + (q * sph + r * cph) * sth / cth]
    )
    # Third column of R = Rz(psi) Ry(theta) Rx(phi): the body z axis in NED.
    ez = jnp.stack([cps * sth * cph + sps * sph, sps * sth * cph - cps * sph, cth * cph])
    acc = jnp.asarray([0.0, 0.0, v.gravity]) + ez * beta[0] / v.mass
    acc = acc - jnp.asarray(v.drag) * x[6:9]
    inertia = jnp.asarray(v.inertia)
    om = x[9:12]
    om_dot = (beta[1:] - jnp.cross(om, inertia * om)) / inertia - jnp.asarray(v.damping) * om
    return jnp.concatenate([x[6:9], euler, acc, om_dot])


def _fly(wp, hold, v: _Vehicle, limits, settle, n, dt):
    """The design model's flight: states ``(n, 12)`` and inputs ``(n, 4)`` every ``dt`` s.

    Classical RK4 (one step per sample) in a scan: the closed loop is smooth between
    waypoint switches, and reverse-mode gradients through a scan compile in seconds.
    """
    n_wp = wp.shape[0]

    def field(t, y):
        k = jnp.clip(jnp.floor(t / hold).astype(int), 0, n_wp - 1)
        ref_dot, beta = _controller(y, wp[k], v, limits, settle)
        return jnp.concatenate([_rigid_body(y[:12], beta, v), ref_dot]), beta

    def step(y, t):
        k1, beta = field(t, y)
        k2 = field(t + dt / 2, y + dt / 2 * k1)[0]
        k3 = field(t + dt / 2, y + dt / 2 * k2)[0]
        k4 = field(t + dt, y + dt * k3)[0]
        return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), (y[:12], beta)

    x0 = jnp.zeros(12).at[:3].set(wp[0, :3]).at[3].set(wp[0, 3])
    y0 = jnp.concatenate([x0, wp[0, :3], jnp.zeros(3), wp[0, 3:4]])
    _, (xs, beta) = jax.lax.scan(step, y0, jnp.arange(n) * dt)
    return xs, beta


def _speed_sum(beta, v: _Vehicle):
    """Sum of the four rotor speeds at thrust ``-beta1`` (equal rotors, ``T = k w^2``)."""
    return 4.0 * jnp.sqrt(jnp.maximum(-beta[:, 0], 0.0) / (4.0 * v.k_thrust))


class _JaxRows:
    """Derivative-form rows of a predicted flight (paper columns and effect terms, JAX).

    ``lift``: the ground effect's columns are formed as if the vehicle flew this much higher
    (robustness to a vehicle whose altitude loop, without integral action, floats above a
    low waypoint on the ground effect's own lift).
    """

    def __init__(self, x, beta, v: _Vehicle, effects: dict, scale: float = 1.0, lift=0.0):
        self.paper = scale * jax.vmap(_paper_features)(x, beta)
        su = _speed_sum(beta, v)
        self.blocks = {}
        for name, e in effects.items():
            kind = _AUX.get(name)
            xe = x
            if kind == "radius":
                aux = jnp.full((x.shape[0], 1), v.radius)
                xe = x.at[:, 2].add(-lift)
            elif kind == "speed":
                aux = su[:, None]
            else:
                aux = jnp.zeros((x.shape[0], 0))
            self.blocks[name] = scale * jax.vmap(lambda xk, bk, ak, e=e: call_terms(e, xk, bk, ak))(
                xe, beta, aux
            )
        self.effects = effects
        self.mask = paper_mask()

    def design(self, eq, spec):
        cols = [self.paper[:, self.mask[:, eq]]]
        labels = [("paper", int(i)) for i in np.flatnonzero(self.mask[:, eq])]
        for name, e in self.effects.items():
            if name not in spec:
                continue
            idx = [i for i, q in enumerate(e.equations) if eq + 1 in q]
            if idx:
                cols.append(self.blocks[name][:, jnp.asarray(idx)])
                labels += [(name, i) for i in idx]
        return jnp.concatenate(cols, axis=1), labels


#: Lags of the residual autocovariance carried from the first flight to a planned one.
LAGS = 10


def _autocovariance(r: np.ndarray, lags: int = LAGS, segments=None) -> np.ndarray:
    """Bartlett-weighted autocovariances ``(lags + 1,)`` of a residual series; with
    ``segments`` (row counts of several flights' rows, one after the other) the lagged
    products within each flight only."""
    r = r - r.mean()
    n = r.shape[0]
    if segments is None:
        g = np.array([r[: n - k] @ r[k:] / n for k in range(lags + 1)])
    else:
        parts = np.split(r, np.cumsum(segments)[:-1])
        g = np.array([sum(p[: p.shape[0] - k] @ p[k:] for p in parts) / n for k in range(lags + 1)])
    return g * (1.0 - np.arange(lags + 1) / (lags + 1))


def _same_flight(segments, k: int) -> np.ndarray | None:
    """``(n - k,)`` indicator that rows ``i`` and ``i + k`` are of one flight (``None`` for
    one flight: every pair is)."""
    if segments is None:
        return None
    seg = np.repeat(np.arange(len(segments)), segments)
    return (seg[:-k] == seg[k:]).astype(float)


def _information(a, labels, targets, gamma, segments=None):
    """Information on the target columns given the others, and their covariance.

    The OLS covariance with the sandwich of the first flight's residual autocovariance
    ``gamma`` (what a HAC standard error estimates: with integral rows of noisy states the
    residual is differenced white noise, and slow columns are measured far better than a
    white-noise formula says). ``segments``: the row counts of several flights' rows (lagged
    products within each flight only). Returns ``(inverse of the targets' covariance,
    covariance)``.
    """
    rms = jax.lax.stop_gradient(jnp.sqrt(jnp.mean(a**2, axis=0)))
    scale = jnp.maximum(rms, 1e-12 * jnp.max(rms) + 1e-300)
    z = a / scale
    g = z.T @ z
    eye = jnp.eye(g.shape[0])
    g = g + 1e-10 * jnp.trace(g) / g.shape[0] * eye
    meat = gamma[0] * (z.T @ z)
    for k in range(1, gamma.shape[0]):
        same = _same_flight(segments, k)
        c = (z[:-k] if same is None else z[:-k] * same[:, None]).T @ z[k:]
        meat = meat + gamma[k] * (c + c.T)
    # The same relative jitter on the meat: a column that is zero on this flight then has a
    # huge variance (no information), not the ridge's zero.
    meat = meat + 1e-10 * jnp.trace(meat) / g.shape[0] * eye
    gi = jnp.linalg.inv(g)
    cov = gi @ meat @ gi / (scale[:, None] * scale[None, :])
    it = np.flatnonzero(np.array([lab in targets for lab in labels]))
    ctt = cov[np.ix_(it, it)]
    return jnp.linalg.inv(ctt), cov


def _residual_energy(y, z):
    """``||y - z b||^2`` of the least-squares fit of ``y`` on the columns ``z``."""
    rms = jax.lax.stop_gradient(jnp.sqrt(jnp.mean(z**2, axis=0)))
    zs = z / jnp.maximum(rms, 1e-12 * jnp.max(rms) + 1e-300)
    g = zs.T @ zs
    g = g + (1e-10 * jnp.trace(g) / g.shape[0] + 1e-20) * jnp.eye(g.shape[0])
    r = y - zs @ jnp.linalg.solve(g, zs.T @ y)
    return jnp.sum(r**2)


def _statistic(q: Question, rows, spec, gamma, v: _Vehicle, base=None) -> dict:
    """A question's information measure (``"log"``, the criterion) and readable statistics.

    ``base``: the named effects' signal per row (eqs 7-9) that the vehicle's own
    disturbances add to any flight (measured on the first flight); a plan's motion comes on
    top of it (ground-effect share only).
    """
    full = dict(spec, **q.spec)
    total, out, mine, others = 0.0, {}, 0.0, 0.0
    for j, labels_t in q.targets.items():
        a, labels = rows.design(j, full)
        info, cov = _information(
            a, labels, set(labels_t), gamma[j], getattr(rows, "segments", None)
        )
        if q.kind == "separate":
            w = jnp.asarray(q.weights[j])
            total = total + w @ info @ w
        else:
            total = total + jnp.trace(info)
        if q.kind == "ground_effect":
            # The signal it would explain at g_e = 1 against what the named effects explain
            # there: discover names an effect only with 10% of the held-out improvement.
            # Both as the parts the rest of the model cannot take up (what a held-out
            # improvement measures): the ground column given every other column, the named
            # effects' fit given the paper's columns.
            it = labels.index(labels_t[0])
            rest = np.array([i for i in range(len(labels)) if i != it])
            paper = np.array([i for i, lab in enumerate(labels) if lab[0] == "paper"])
            mine = mine + _residual_energy(a[:, it] / v.mass, a[:, rest])
            fit = sum(c * a[:, labels.index(lab)] for lab, c in q.weights.get(j, ()))
            if q.weights.get(j):
                others = others + _residual_energy(fit, a[:, paper])
        if q.kind == "mass" and not isinstance(a, jax.core.Tracer):
            cov = np.asarray(cov)
            i10, i1 = labels.index(("paper", _INV_MASS)), labels.index(("paper", 0))
            out["correlation"] = float(cov[i1, i10] / math.sqrt(cov[i1, i1] * cov[i10, i10]))
    out["log"] = jnp.log(total + 1e-300)
    out["information"] = total
    if q.kind == "ground_effect":
        out["others_by_row"] = others / a.shape[0]
        if base is not None:
            others = others + base * a.shape[0]
        out["share"] = mine / (mine + others + 1e-300)
        # Reward a share of the signal above 25% (twice discover's 10% rule, in log-odds).
        out["log_share"] = jnp.log(mine + 1e-300) - jnp.log(others + 1e-300) - math.log(1 / 3)
    return out


def _key(q: Question) -> str:
    return q.kind if q.kind != "inertia" else f"inertia_{'xyz'[q.axis]}"


def _readable(q: Question, stat: dict, v: _Vehicle, x, radius) -> dict:
    info = float(stat["information"])
    if q.kind == "ground_effect":
        share = float(np.mean(-np.asarray(x)[:, 2] < 3.0 * radius))
        return {
            "time_near_ground": share,
            "g_e_std": v.mass / math.sqrt(max(info, 1e-300)),
            "signal_share": float(stat["share"]),
        }
    if q.kind == "separate":
        k = sum(len(t) for t in q.targets.values())
        return {"wald": info + k, "dof": k, "p": float(chi2_sf(info + k, k))}
    if q.kind == "mass":
        rel = v.mass / math.sqrt(max(info, 1e-300))
        return {"mass_relative_std": rel, "correlation": stat.get("correlation", math.nan)}
    rel = v.inertia[q.axis] / math.sqrt(max(info, 1e-300))
    return {"inertia_relative_std": rel}


def _target(q: Question, v: _Vehicle) -> float:
    """Log of the information that answers a question with a margin of two."""
    if q.kind == "ground_effect":
        return 2.0 * math.log(v.mass / 0.05)  # g_e to +-0.05 (a test at 20 sigma)
    if q.kind == "separate":
        return math.log(40.0)  # expected Wald 40: p about 1e-8 on 3 dof
    if q.kind == "mass":
        return 2.0 * math.log(v.mass / 0.01)  # std(1/m) m = 1%: the mass to 1%
    return 2.0 * math.log(v.inertia[q.axis] / 0.01)


def _goal(c):
    """Reward of a question's log information above its target ``c``: slope 1 below, 0.1
    above (a plan answers every question before it polishes one)."""
    return -0.5 * jax.nn.softplus(-2.0 * c) + 0.1 * c


def _answered(q: Question, r: dict) -> bool:
    if q.kind == "ground_effect":
        return r["time_near_ground"] >= 0.02 and r["g_e_std"] < 0.2 and r["signal_share"] >= 0.15
    if q.kind == "separate":
        return r["p"] < 1e-3
    if q.kind == "mass":
        # discover's rule: identified at a relative standard error of 2% (the f1/f10
        # correlation is then reported only if one of the two is looser than that).
        return r["mass_relative_std"] <= 0.02
    return r["inertia_relative_std"] <= 0.02


# --- the plan's parameters ------------------------------------------------------------------


def _to_plan(p, box):
    bx, by, zmin, zmax = box
    x = bx * jnp.tanh(p[:, 0])
    y = by * jnp.tanh(p[:, 1])
    z = -(zmin + (zmax - zmin) * jax.nn.sigmoid(p[:, 2]))
    yaw = 0.9 * jnp.pi * jnp.tanh(p[:, 3])
    return jnp.stack([x, y, z, yaw], axis=1)


def _penalty(x, beta, v: _Vehicle, limits):
    speed = jnp.linalg.norm(x[:, 6:9], axis=1)
    tilt = jnp.arccos(jnp.clip(jnp.cos(x[:, 4]) * jnp.cos(x[:, 5]), -1.0, 1.0))
    excess = (
        jax.nn.relu(speed / limits["max_speed"] - 1.0) ** 2
        + jax.nn.relu(tilt / limits["max_tilt"] - 1.0) ** 2
        + jax.nn.relu(-beta[:, 0] / (limits["max_thrust"] * v.mass * v.gravity) - 1.0) ** 2
        + jax.nn.relu(1.0 - (-x[:, 2]) / limits["min_height"]) ** 2
        # Descend slowly near the ground: a loose loop overshoots a fast descent by
        # decimetres (0.3 m/s at the clearance, 1 m/s more per metre above it).
        + jax.nn.relu(x[:, 8] / (0.3 + (-x[:, 2] - limits["min_height"])) - 1.0) ** 2
    )
    return 1000.0 * jnp.mean(excess)


#: Structured first guesses (besides random ones): heights alternating near the ground;
#: alternating between low and high; corner to corner at alternating heights.
_STARTS = ("near_ground", "up_down", "corners")


def _structured(n: int, box, radius) -> jnp.ndarray:
    """Unconstrained parameters ``(len(_STARTS), n, 4)`` of the structured first guesses."""
    bx, by, zmin, zmax = box
    alt = np.arange(n) % 2

    def height(h):
        frac = np.clip((np.asarray(h, float) - zmin) / (zmax - zmin), 1e-3, 1 - 1e-3)
        return np.log(frac / (1 - frac))

    def xy(frac):
        return np.arctanh(np.clip(frac, -0.999, 0.999))

    out = np.zeros((len(_STARTS), n, 4))
    out[0, :, 2] = height(np.where(alt, zmin + 0.1 * (3 * radius - zmin), 3 * radius))
    out[1, :, 2] = height(np.where(alt, zmin + 0.1 * (zmax - zmin), 0.8 * zmax))
    out[2, :, 0] = xy(np.where(alt, 0.7, -0.7))
    out[2, :, 1] = xy(np.where(np.arange(n) % 4 < 2, 0.7, -0.7))
    out[2, :, 2] = height(np.where(alt, 0.25 * zmax, 0.75 * zmax))
    return jnp.asarray(out)


def _check_limits(duration, box, n_waypoints, limits, rotor_radius, qs):
    bx, by, zmax = box
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be positive seconds; got {duration}.")
    if not all(math.isfinite(b) and b > 0 for b in box):
        raise ValueError(f"box (X, Y, ZMAX) must be positive metres; got {tuple(box)}.")
    if n_waypoints < 2:
        raise ValueError(f"n_waypoints must be at least 2; got {n_waypoints}.")
    if duration / n_waypoints < 1.0:
        raise ValueError(
            f"{n_waypoints} waypoints in {duration} s hold each for less than 1 s, shorter than "
            "a vehicle's position loop settles; use fewer waypoints or a longer duration."
        )
    for k in ("max_speed", "max_tilt", "max_thrust", "min_height"):
        if not (math.isfinite(limits[k]) and limits[k] > 0):
            raise ValueError(f"{k} must be positive; got {limits[k]}.")
    if limits["max_thrust"] <= 1.05:
        raise ValueError(
            f"max_thrust = {limits['max_thrust']} (x hover) leaves no thrust to manoeuvre; "
            "at least 1.05 is needed."
        )
    if limits["max_tilt"] >= math.pi / 2:
        raise ValueError(f"max_tilt must be below pi/2 rad; got {limits['max_tilt']}.")
    if limits["min_height"] >= zmax:
        raise ValueError(
            f"min_height ({limits['min_height']} m) must be below the box's ZMAX ({zmax} m)."
        )
    if any(q.kind == "ground_effect" for q in qs) and limits["min_height"] >= 3.0 * rotor_radius:
        raise ValueError(
            f"ground effect is testable only below 3 rotor radii ({3 * rotor_radius:.3g} m) but "
            f"min_height is {limits['min_height']} m; lower min_height or drop the question."
        )


def _first_flight_noise(flights, report, named, effects, radius, factor):
    """Residual autocovariances of the report's model on the flights so far, per equation, at
    the logged rate ``(12, LAGS + 1)`` and at the design rate (rows aggregated ``factor`` at
    a time: summed integral rows, averaged derivative rows), and its refit coefficients (to
    check the report is of this vehicle), and the rows themselves. Several flights: their
    rows flight by flight (:func:`flight_rows`), lagged products and aggregates within each."""
    rows = flight_rows(flights, tuple(effects.values()), radius, report["mode"] == "derivatives")
    segments = getattr(rows, "segments", None)
    sizes = [rows.b.shape[0]] if segments is None else list(segments)
    logged, design, coef = np.zeros((12, LAGS + 1)), np.zeros((12, LAGS + 1)), {}
    for j in range(12):
        a, labels = rows.design(j, named)
        c, *_ = np.linalg.lstsq(a, rows.b[:, j], rcond=None)
        r = rows.b[:, j] - a @ c
        logged[j] = _autocovariance(r, LAGS, segments)
        aggs = []
        for part in np.split(r, np.cumsum(sizes)[:-1]):
            m = (part.shape[0] // factor) * factor
            blocks = part[:m].reshape(-1, factor)
            aggs.append(blocks.sum(axis=1) if rows.mode == "integral" else blocks.mean(axis=1))
        agg = np.concatenate(aggs)
        lags = min(LAGS, max(agg.shape[0] // 10, 1))
        g = _autocovariance(agg, lags, None if segments is None else [p.shape[0] for p in aggs])
        design[j, : g.shape[0]] = g
        for lab, val in zip(labels, c, strict=True):
            coef[(lab, j)] = float(val)
    return logged, design, coef, rows


def _check_vehicle(report, coef):
    for a, rec in enumerate(report["physical"].get("inertia", [])):
        ci = coef.get((("paper", _INV_INERTIA[a]), 9 + a))
        if ci is None or not rec.get("identified", True) or not rec["value"]:
            continue
        mine = 1.0 / ci if ci else math.inf
        if not abs(mine - rec["value"]) <= 0.1 * abs(rec["value"]) + 5 * abs(rec.get("std") or 0):
            raise ValueError(
                f"the report's I_{'xyz'[a]}{'xyz'[a]} = {rec['value']:.4g} kg m^2 but this "
                f"flight's refit reads {mine:.4g}: the report is of another vehicle or another "
                "log; pass the flight(s) the report was made from."
            )


def _vehicle(report, flight, radius) -> _Vehicle:
    phys = report["physical"]
    mass, gravity = phys["mass"]["value"], phys["gravity"]["value"]
    if not (mass and mass > 0 and gravity and gravity > 0) or not phys["mass"]["identified"]:
        # Not identified: the hover thrust fixes only m g; take g = 9.81 and m from it.
        beta1 = np.asarray(flight.beta)[:, 0]
        gravity = 9.81
        mass = float(-np.median(beta1)) / gravity
    inertia = tuple(float(r["value"]) for r in phys["inertia"])
    effects = phys.get("effects", {})
    drag, damping = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    if "linear_drag" in effects:
        drag = tuple(float(effects["linear_drag"][k]["value"]) for k in ("k_x", "k_y", "k_z"))
    if "rate_damping" in effects:
        damping = tuple(float(effects["rate_damping"][k]["value"]) for k in ("d_p", "d_q", "d_r"))
    k_thrust = 1.0
    if flight.u is not None:
        u2 = np.sum(np.asarray(flight.u) ** 2, axis=1)
        k_thrust = float(np.median(-np.asarray(flight.beta)[:, 0] / np.maximum(u2, 1e-12)))
        if "rotor_drag" in effects:
            k_rd = float(effects["rotor_drag"]["k_rd"]["value"])
            su = float(np.median(np.sum(np.asarray(flight.u), axis=1)))
            drag = (k_rd * su / mass, k_rd * su / mass, drag[2])
    return _Vehicle(mass, inertia, gravity, drag, damping, k_thrust, radius)


def design_experiment(
    flight: Flight | str | os.PathLike,
    report,
    *,
    duration: float = 20.0,
    box: tuple[float, float, float] = (2.0, 2.0, 3.0),
    n_waypoints: int | None = None,
    settle: tuple[float, ...] = SETTLE,
    max_speed: float = 1.5,
    max_tilt: float = 0.35,
    max_thrust: float = 1.8,
    min_height: float | None = None,
    rotor_radius: float | None = None,
    key=None,
    n_starts: int = 24,
    steps: int = 40,
    n_random: int = 8,
    questions: tuple[str, ...] | None = None,
) -> ExperimentPlan:
    """Plan the next flight so that it answers what ``report`` left open.

    Args:
        flight: the flight or flights the report was made from (a :class:`~sindyjax.data.
            Flight`, a list of flights, a :class:`~sindyjax.FlightSet` or log paths, as given
            to :func:`~sindyjax.discover`); their noise sets the predicted statistics, and
            "first flight" in the plan's statistics means all of them together.
        report: the :class:`DiscoveryReport`, its ``to_dict()``, or the path of its JSON.
        duration: plan length in s (at most this; waypoints are held for equal times).
        box: ``(X, Y, ZMAX)``: the plan stays within ``|x| <= X``, ``|y| <= Y`` and
            ``min_height <= height <= ZMAX`` (m, NED ``z = -height``); waypoints keep a
            quarter second at ``max_speed`` from the walls and the ceiling, for the overshoot
            of a loose position loop.
        n_waypoints: waypoints in the plan (default: one per 3 s, at least 2).
        settle: settling times (s) of the vehicle's position controller the plan must still
            work for (the criterion is averaged over them).
        max_speed, max_tilt, max_thrust: speed (m/s), tilt (rad) and thrust (multiple of the
            hover thrust, a proxy for rotor saturation) limits of every predicted flight.
        min_height: ground clearance in m (default 1.5 rotor radii).
        rotor_radius: in m (default: the report's).
        key: PRNG key of the random starts (default ``jax.random.PRNGKey(0)``).
        n_starts, steps: random plans tried, and gradient steps from the best two.
        n_random: random plans of the same length and limits scored as the baseline.
        questions: answer only these kinds of open question (``"ground_effect"``,
            ``"separate"``, ``"mass"``, ``"inertia"``; default all). Questions pull apart
            (the ground effect wants slow flight near the ground, separating drags wants
            speed), so one plan per question answers each more surely.

    Returns:
        The :class:`ExperimentPlan` (waypoints, per question the predicted statistics for the
        plan, the first flight and the random baseline; write it with :meth:`to_csv`).

    Raises:
        ValueError: a report that is not a discovery report or is of another vehicle, a
            report with no open question a flight can answer, impossible limits.
    """
    import optax

    report = _load_report(report)
    flights = as_flights(flight, "flight")
    n_given = len(flights)
    # Medians, rotor speeds and the time near the ground over all flights; rows and residual
    # correlations flight by flight (_first_flight_noise).
    flight = joined_flight(flights)
    radius = float(rotor_radius if rotor_radius is not None else report.get("rotor_radius", 0.033))
    qs, cannot = open_questions(report)
    if questions is not None:
        kinds = {q.kind for q in qs}
        unknown = [
            k for k in questions if k not in ("ground_effect", "separate", "mass", "inertia")
        ]
        if unknown:
            raise ValueError(
                f"questions: unknown kind(s) {unknown}; choose from ground_effect, separate, "
                "mass, inertia."
            )
        missing = [k for k in questions if k not in kinds]
        if missing:
            raise ValueError(
                f"questions: the report leaves no {', '.join(missing)} question open (open: "
                f"{', '.join(sorted(kinds)) or 'none'})."
            )
        qs = tuple(q for q in qs if q.kind in questions)
    if not qs:
        raise ValueError(
            "the report leaves no open question a flight plan can answer (everything testable "
            "was tested, named effects are separable, the vehicle constants are identified)"
            + (
                "; what stays open: " + "; ".join(f"{c['name']}: {c['reason']}" for c in cannot)
                if cannot
                else ""
            )
            + "."
        )
    n_waypoints = n_waypoints or max(2, int(round(duration / 3.0)))
    limits = {
        "max_speed": float(max_speed),
        "max_tilt": float(max_tilt),
        "max_thrust": float(max_thrust),
        "min_height": float(1.5 * radius if min_height is None else min_height),
    }
    _check_limits(float(duration), tuple(map(float, box)), int(n_waypoints), limits, radius, qs)
    if not settle or not all(s > 0 for s in settle):
        raise ValueError(f"settle must be positive settling times in s; got {settle}.")
    named = _named(report)
    effects = {n: _effect(n) for n in [*named, *(k for q in qs for k in q.spec)]}
    if any(e.needs_rotor_speeds for e in effects.values()) and flight.u is None:
        raise ValueError(
            "the report's model needs rotor speeds u1..u4 but this flight has none: the report "
            "is of another log."
        )
    dt = float(np.median(np.diff(np.asarray(flights[0].t))))
    dt_design = max(0.04, dt)
    factor = max(int(round(dt_design / dt)), 1)
    gamma, gamma_design, coef, rows1 = _first_flight_noise(
        flights, report, named, effects, radius, factor
    )
    _check_vehicle(report, coef)
    v = _vehicle(report, flight, radius)
    # Waypoints a quarter second at the speed limit inside the box's walls and ceiling: a
    # loose loop overshoots a waypoint by about that (measured on an independent autopilot).
    margin = min(0.25 * limits["max_speed"], 0.25 * min(box))
    box4 = (
        float(box[0]) - margin,
        float(box[1]) - margin,
        limits["min_height"],
        max(float(box[2]) - margin, 0.5 * (limits["min_height"] + float(box[2]))),
    )
    hold = float(duration) / n_waypoints
    n_design = int(round(duration / dt_design)) + 1
    g_design = jnp.asarray(gamma_design)
    jeffects = {n: e for n, e in effects.items() if n in _AUX or e.aux is None}
    # The named effects' signal that the vehicle's own disturbances put in any flight
    # (rows of the first flight, at the logged and at the design rate).
    base, base_design = {}, {}
    for q in qs:
        if q.kind == "ground_effect":
            base[q.kind] = float(_statistic(q, rows1, named, gamma, v)["others_by_row"])
            sub = slice(None, None, factor)
            rows_sub = _JaxRows(
                jnp.asarray(flight.x)[sub],
                jnp.asarray(flight.beta)[sub],
                v,
                jeffects,
                dt_design if report["mode"] == "integral" else 1.0,
            )
            base_design[q.kind] = float(
                _statistic(q, rows_sub, named, jnp.asarray(gamma_design), v)["others_by_row"]
            )
    row_scale = dt_design if report["mode"] == "integral" else 1.0
    settles = jnp.asarray(settle, float)

    def score(p):
        wp = _to_plan(p, box4)

        def one(st):
            x, beta = _fly(wp, hold, v, limits, st, n_design, dt_design)
            rows = _JaxRows(x, beta, v, jeffects, row_scale, lift=0.5 * radius)
            logs = 0.0
            for q in qs:
                stat = _statistic(q, rows, named, g_design, v, base_design.get(q.kind))
                logs = logs + _goal(stat["log"] - _target(q, v))
                if "log_share" in stat:
                    logs = logs + _goal(stat["log_share"])
            return logs - _penalty(x, beta, v, limits)

        # A soft minimum over the settling times: the plan must work for the slowest loop.
        vals = jax.vmap(one)(settles)
        return -0.5 * jax.nn.logsumexp(-vals / 0.5, b=1.0 / vals.shape[0])

    key = jax.random.PRNGKey(0) if key is None else key
    k_start, k_rand = jax.random.split(key)
    starts = jax.random.normal(k_start, (n_starts, n_waypoints, 4))
    starts = starts.at[: len(_STARTS)].set(_structured(n_waypoints, box4, radius)[:n_starts])
    scores = np.asarray(jax.jit(jax.vmap(score))(starts))
    scores = np.where(np.isfinite(scores), scores, -np.inf)
    best = starts[np.argsort(-scores)[: min(2, n_starts)]]
    opt = optax.adam(0.1)
    grad = jax.jit(jax.vmap(jax.value_and_grad(score)))
    state = jax.vmap(opt.init)(best)
    top, top_val = best[0], float(np.max(scores))
    history = [top_val]
    for _ in range(steps):
        vals, g = grad(best)
        vals = np.asarray(vals)
        i = int(np.nanargmax(np.where(np.isfinite(vals), vals, -np.inf)))
        if np.isfinite(vals[i]) and vals[i] > top_val:
            top, top_val = best[i], float(vals[i])
        history.append(top_val)
        g = jax.tree_util.tree_map(lambda a: -jnp.nan_to_num(a), g)
        updates, state = jax.vmap(opt.update)(g, state, best)
        best = optax.apply_updates(best, updates)
    waypoints = np.asarray(_to_plan(top, box4))
    randoms = np.asarray(jax.random.normal(k_rand, (n_random, n_waypoints, 4)))

    tsl = np.arange(int(round(duration / dt)) + 1) * dt
    fly_logged = jax.jit(jax.vmap(lambda wp, st: _fly(wp, hold, v, limits, st, tsl.shape[0], dt)))

    def predict(wps, sts):
        """Predicted flights at the logged sample period, their statistics and limits."""
        xs, betas = fly_logged(jnp.asarray(wps), jnp.asarray(sts, float))
        return [
            _evaluate(x, beta) for x, beta in zip(np.asarray(xs), np.asarray(betas), strict=True)
        ]

    def _evaluate(x, beta):
        x, beta = np.asarray(x), np.asarray(beta)
        u = None
        if flight.u is not None:
            u = np.repeat(np.asarray(_speed_sum(jnp.asarray(beta), v))[:, None] / 4.0, 4, axis=1)
        dx = None
        if report["mode"] == "derivatives":
            dx = np.asarray(jax.vmap(lambda a, b: _rigid_body(a, b, v))(x, beta))
        pf = Flight(np.asarray(tsl), x, beta, u=u, dx=dx)
        rows = FlightRows(
            pf, tuple(effects.values()), radius, report["mode"] == "derivatives", smoothing=1
        )
        stats = {}
        for q in qs:
            st_q = _statistic(q, rows, named, gamma, v, base.get(q.kind))
            stats[_key(q)] = _readable(q, st_q, v, x, radius)
        speed = np.linalg.norm(x[:, 6:9], axis=1)
        tilt = np.arccos(np.clip(np.cos(x[:, 4]) * np.cos(x[:, 5]), -1, 1))
        seen = {
            "max_speed": float(speed.max()),
            "max_tilt": float(tilt.max()),
            "max_thrust": float((-beta[:, 0]).max() / (v.mass * v.gravity)),
            "min_height": float((-x[:, 2]).min()),
            "max_abs_x": float(np.abs(x[:, 0]).max()),
            "max_abs_y": float(np.abs(x[:, 1]).max()),
            "max_height": float((-x[:, 2]).max()),
        }
        return stats, seen, pf

    first = {}
    for q in qs:
        st_q = _statistic(q, rows1, named, gamma, v)
        first[_key(q)] = _readable(q, st_q, v, np.asarray(flight.x), radius)
    predicted, seen, flights = {}, {}, {}
    out = predict(np.repeat(waypoints[None], len(settle), axis=0), settle)
    for st, (stats, sn, pf) in zip(settle, out, strict=True):
        predicted[st], seen[st], flights[st] = stats, sn, pf
    mid = settle[len(settle) // 2]
    rand_wp = np.asarray(jax.vmap(lambda r: _to_plan(r, box4))(jnp.asarray(randoms)))
    random_stats = [r[0] for r in predict(rand_wp, [mid] * n_random)]
    return ExperimentPlan(
        waypoints=np.column_stack([np.arange(n_waypoints) * hold, waypoints]),
        duration=float(duration),
        questions=tuple(qs),
        unanswerable=tuple(cannot),
        predicted=predicted,
        first=first,
        random=random_stats,
        seen=seen,
        limits=dict(limits, box=tuple(map(float, box))),
        settle=tuple(map(float, settle)),
        history=tuple(history),
        flights=flights,
        answered={_key(q): all(_answered(q, predicted[st][_key(q)]) for st in settle) for q in qs},
        rotor_radius=radius,
        n_flights=n_given,
    )
