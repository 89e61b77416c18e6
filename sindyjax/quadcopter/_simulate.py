"""A jitted, vmappable sampled-data closed-loop simulator of the paper's quadcopter.

A controller runs at the sample period ``T`` (default 5 ms, as on the Parrot minidrones). At each
sample it reads the state, computes ``beta`` (altitude, position and attitude PD loops around a
take-off-and-climb reference), adds an excitation signal on all four channels, converts to rotor
speeds through the inverse mixer with the rotor-speed limits, and recomputes the ``beta`` the
saturated rotors deliver. That command is held until the next sample (zero-order hold). Between
samples the plant is integrated by classical RK4 with ``substeps`` steps, or by diffrax
(adaptive Tsit5), inside one ``lax.scan`` over the samples; because the input is constant on
each interval, the right-hand side is smooth there and a per-interval integrator is exact up
to its truncation error.

Why RK4 by default (``benchmarks/bench_simulator.py``, results in
``benchmarks/results/simulator.json``; batch of 256 default 2001-sample flights on an idle 2-core
machine): RK4 with 2 substeps has a largest state error of 1.3e-9 against Dopri8 at rtol 1e-12 and
runs at 314 flights/s, 1.9x diffrax Tsit5 (164 flights/s; it takes at least two steps per 5 ms
interval and is then accurate to 1e-13) and 500x SciPy ``solve_ivp`` on the same closed loop
(0.63 flights/s). At equal accuracy diffrax wins: RK4 needs 8 substeps for 5e-12 and then runs at
134 flights/s. Errors of 1e-9 are five orders below the smallest measurement noise studied, so
the cheaper scheme is the default; choose ``integrator="tsit5"`` (or ``"dopri8"``) for reference
accuracy.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, Float, Int, PRNGKeyArray
from ..data._flight import Flight
from ._dynamics import beta_to_rotor_speeds, mixer_matrix, plant_rhs
from ._params import QuadParams
from ._params import _f as _params_f

__all__ = [
    "EXCITATION_KINDS",
    "Excitation",
    "FlightConfig",
    "excitation_signal",
    "hover_input",
    "reference_altitude",
    "simulate",
    "simulate_batch",
]

#: Excitation signal kinds, indexed by :attr:`Excitation.kind`.
EXCITATION_KINDS = ("multisine", "prbs", "chirp", "none")


def _f(v):
    return _params_f(v)


def _kind(v):
    if isinstance(v, str):
        if v not in EXCITATION_KINDS:
            raise ValueError(f"unknown excitation kind {v!r}; choose one of {EXCITATION_KINDS}.")
        v = EXCITATION_KINDS.index(v)
    if isinstance(v, int):
        # A device transfer, not a convert_element_type program (see _params._f).
        return jax.device_put(np.asarray(v, dtype=np.int32))
    return jnp.asarray(v, dtype=jnp.int32)


class Excitation(eqx.Module):
    """Perturbations added to the controller's ``beta`` on all four channels.

    Amplitudes are RMS values in physical units normalised per channel: ``thrust`` as a
    fraction of the hover force ``m g``, ``roll``, ``pitch`` and ``yaw`` as angular
    accelerations in rad/s^2 (the torque is that times the axis inertia). Defaults: 10% of
    ``m g``, 60, 60 and 2 rad/s^2 (yaw authority of these rotors is about 6 rad/s^2).

    Attributes:
        kind: ``"multisine"`` (8 sines per channel, log-spaced 0.2-8 Hz, random phases),
            ``"prbs"`` (random +-amplitude, switching every ``prbs_hold`` samples; 1 gives a new
            level every sample), ``"chirp"`` (0.1 to 10 Hz linear sweep) or ``"none"``. An
            integer index into :data:`EXCITATION_KINDS` is accepted so it can be vmapped.
        thrust, roll, pitch, yaw: RMS amplitudes as above.
        prbs_hold: samples per PRBS level.
    """

    kind: Int[Array, ""] = eqx.field(default="multisine", converter=_kind)
    thrust: Float[Array, ""] = eqx.field(default=0.1, converter=_f)
    roll: Float[Array, ""] = eqx.field(default=60.0, converter=_f)
    pitch: Float[Array, ""] = eqx.field(default=60.0, converter=_f)
    yaw: Float[Array, ""] = eqx.field(default=2.0, converter=_f)
    prbs_hold: int = eqx.field(default=4, static=True)


class FlightConfig(eqx.Module):
    """Scenario, controller and integrator settings of a simulated flight.

    Attributes:
        n_samples: number of samples ``m`` (2001 gives the paper's 10 s at 5 ms).
        dt: sample period ``T`` in s (controller rate; inputs held in between).
        altitude: final altitude in m (climb to ``z = -altitude`` in NED).
        climb_time: duration of the smooth (quintic) climb in s; then hold.
        excitation: the :class:`Excitation`.
        kp_z, kd_z: altitude loop gains (1/s^2, 1/s).
        kp_xy, kd_xy: horizontal position loop gains.
        kp_att, kd_att: roll and pitch attitude gains.
        kp_yaw, kd_yaw: yaw gains.
        max_tilt: limit on the commanded roll and pitch in rad.
        yaw_amplitude, yaw_frequency: a heading reference ``A (1 - cos(2 pi f t))`` that spins the
            vehicle so that the gyroscopic couplings of eqs 15-17 (``q r``, ``p r``, ``p q``) are
            excited; set the amplitude to 0 for a fixed heading.
        x0: initial state ``(12,)`` (default: at rest at the origin, on the ground plane).
        integrator: ``"rk4"`` (fixed step, default) or ``"tsit5"`` (diffrax, adaptive, tolerances
            ``rtol``/``atol``) or ``"dopri8"`` (diffrax, for tight references).
        substeps: RK4 steps per sample interval.
        rtol, atol: tolerances of the diffrax integrators.
    """

    n_samples: int = eqx.field(default=2001, static=True)
    dt: Float[Array, ""] = eqx.field(default=0.005, converter=_f)
    altitude: Float[Array, ""] = eqx.field(default=1.5, converter=_f)
    climb_time: Float[Array, ""] = eqx.field(default=5.0, converter=_f)
    excitation: Excitation = eqx.field(default_factory=Excitation)
    kp_z: Float[Array, ""] = eqx.field(default=9.0, converter=_f)
    kd_z: Float[Array, ""] = eqx.field(default=4.2, converter=_f)
    kp_xy: Float[Array, ""] = eqx.field(default=2.0, converter=_f)
    kd_xy: Float[Array, ""] = eqx.field(default=2.0, converter=_f)
    kp_att: Float[Array, ""] = eqx.field(default=400.0, converter=_f)
    kd_att: Float[Array, ""] = eqx.field(default=28.0, converter=_f)
    kp_yaw: Float[Array, ""] = eqx.field(default=100.0, converter=_f)
    kd_yaw: Float[Array, ""] = eqx.field(default=20.0, converter=_f)
    max_tilt: Float[Array, ""] = eqx.field(default=0.35, converter=_f)
    yaw_amplitude: Float[Array, ""] = eqx.field(default=2.5, converter=_f)
    yaw_frequency: Float[Array, ""] = eqx.field(default=0.15, converter=_f)
    x0: Float[Array, "12"] = eqx.field(default_factory=lambda: np.zeros(12), converter=_f)
    integrator: str = eqx.field(default="rk4", static=True)
    substeps: int = eqx.field(default=2, static=True)
    rtol: float = eqx.field(default=1e-8, static=True)
    atol: float = eqx.field(default=1e-10, static=True)

    def __check_init__(self):
        if self.integrator not in ("rk4", "tsit5", "dopri8"):
            raise ValueError(
                f"integrator must be 'rk4', 'tsit5' or 'dopri8'; got {self.integrator!r}."
            )
        if self.n_samples < 2:
            raise ValueError(f"n_samples must be at least 2; got {self.n_samples}.")
        if self.substeps < 1:
            raise ValueError(f"substeps must be at least 1; got {self.substeps}.")


def hover_input(params: QuadParams) -> Float[Array, "4"]:
    """Trim input of the paper's model at hover: ``beta = (-m g, 0, 0, 0)``."""
    return jnp.stack([-params.mass * params.gravity, 0.0 * params.mass, 0.0, 0.0])


def reference_altitude(t: Float[Array, ""], config: FlightConfig):
    """Quintic take-off reference: ``(z_ref, vz_ref, az_ref)`` in NED (z negative up)."""
    tc = config.climb_time
    s = jnp.clip(t / tc, 0.0, 1.0)
    inside = (t >= 0) & (t <= tc)
    pos = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel = jnp.where(inside, (30 * s**2 - 60 * s**3 + 30 * s**4) / tc, 0.0)
    acc = jnp.where(inside, (60 * s - 180 * s**2 + 120 * s**3) / tc**2, 0.0)
    h = config.altitude
    return -h * pos, -h * vel, -h * acc


def _controller(t, x, config: FlightConfig, params: QuadParams):
    zr, vzr, azr = reference_altitude(t, config)
    g, m = params.gravity, params.mass
    psi, theta, phi = x[3], x[4], x[5]
    az = azr - config.kp_z * (x[2] - zr) - config.kd_z * (x[8] - vzr)
    tilt = jnp.clip(jnp.cos(theta) * jnp.cos(phi), 0.5, 1.0)
    b1 = m * (az - g) / tilt
    ax = -config.kp_xy * x[0] - config.kd_xy * x[6]
    ay = -config.kp_xy * x[1] - config.kd_xy * x[7]
    cps, sps = jnp.cos(psi), jnp.sin(psi)
    theta_des = jnp.clip((-cps * ax - sps * ay) / g, -config.max_tilt, config.max_tilt)
    phi_des = jnp.clip((-sps * ax + cps * ay) / g, -config.max_tilt, config.max_tilt)
    b2 = params.ixx * (config.kp_att * (phi_des - phi) - config.kd_att * x[9])
    b3 = params.iyy * (config.kp_att * (theta_des - theta) - config.kd_att * x[10])
    w_yaw = 2 * jnp.pi * config.yaw_frequency
    # 1 - cos: the heading reference and its rate both start at zero (no step at take-off).
    psi_ref = config.yaw_amplitude * (1.0 - jnp.cos(w_yaw * t))
    r_ref = config.yaw_amplitude * w_yaw * jnp.sin(w_yaw * t)
    b4 = params.izz * (config.kp_yaw * (psi_ref - psi) + config.kd_yaw * (r_ref - x[11]))
    return jnp.stack([b1, b2, b3, b4])


def excitation_signal(
    key: PRNGKeyArray, t: Float[Array, " m"], excitation: Excitation, params: QuadParams
) -> Float[Array, "m 4"]:
    """The excitation ``delta_beta(t)`` in N and N m for every sample (see :class:`Excitation`)."""
    k_ph, k_prbs, k_ch = jax.random.split(key, 3)
    n_sines = 8
    freqs = jnp.logspace(jnp.log10(0.2), jnp.log10(8.0), n_sines)
    phases = jax.random.uniform(k_ph, (4, n_sines), maxval=2 * jnp.pi)
    # Interleave the frequencies between channels so they are not all identical.
    ch_freqs = freqs[None, :] * (1.0 + 0.07 * jnp.arange(4))[:, None]
    arg = 2 * jnp.pi * ch_freqs[None] * t[:, None, None] + phases[None]
    multisine = jnp.sqrt(2.0 / n_sines) * jnp.sum(jnp.sin(arg), axis=-1)
    n_levels = -(-t.shape[0] // excitation.prbs_hold)
    levels = jnp.where(jax.random.bernoulli(k_prbs, 0.5, (n_levels, 4)), 1.0, -1.0)
    prbs = jnp.repeat(levels, excitation.prbs_hold, axis=0)[: t.shape[0]]
    duration = t[-1] - t[0] + 1e-12
    f0, f1 = 0.1, 10.0
    tt = t - t[0]
    chirp_phase = 2 * jnp.pi * (f0 * tt + 0.5 * (f1 - f0) * tt**2 / duration)
    offsets = jax.random.uniform(k_ch, (4,), maxval=2 * jnp.pi)
    chirp = jnp.sqrt(2.0) * jnp.sin(chirp_phase[:, None] + offsets[None, :])
    signals = jnp.stack([multisine, prbs, chirp, jnp.zeros_like(chirp)])
    shape = jnp.take(signals, excitation.kind, axis=0)
    scale = jnp.stack(
        [
            -excitation.thrust * params.mass * params.gravity,
            excitation.roll * params.ixx,
            excitation.pitch * params.iyy,
            excitation.yaw * params.izz,
        ]
    )
    return shape * scale[None, :]


def _produced_speeds(u_cmd, w0, tau, s):
    """Rotor speeds a time ``s`` after a sample, first-order lag towards the held command."""
    decay = jnp.where(tau > 0, jnp.exp(-s / jnp.where(tau > 0, tau, 1.0)), 0.0)
    return u_cmd + (w0 - u_cmd) * decay


# The right-hand sides as nested programs: a scan step evaluates the plant five times (the
# sample's derivative and four RK4 stages); inlined, each copy is traced and lowered again
# (about 200 equations each). As jitted calls they are traced and lowered once per process
# and XLA inlines them at compilation, so the compiled program and its results are unchanged
# and a warm `sindyjax simulate` lowers the simulator in about half the time.
_plant_rhs = jax.jit(plant_rhs)


@jax.jit
def _interval_rhs(s, x, u_cmd, w0, params):
    w = _produced_speeds(u_cmd, w0, params.effects.motor_lag, s)
    beta = mixer_matrix(params) @ (w**2)
    return _plant_rhs(x, beta, params, w)


def _step_rk4(x, u_cmd, w0, params, dt, substeps):
    h = dt / substeps

    def one(i, x):
        s = i * h
        k1 = _interval_rhs(s, x, u_cmd, w0, params)
        k2 = _interval_rhs(s + h / 2, x + h / 2 * k1, u_cmd, w0, params)
        k3 = _interval_rhs(s + h / 2, x + h / 2 * k2, u_cmd, w0, params)
        k4 = _interval_rhs(s + h, x + h * k3, u_cmd, w0, params)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return jax.lax.fori_loop(0, substeps, one, x)


def _step_diffrax(x, u_cmd, w0, params, dt, config):
    # Imported here: diffrax takes about 0.2 s to import and only the tsit5/dopri8
    # integrators use it (the default RK4, `sindyjax simulate`, `control` and `reproduce` not).
    import diffrax as dfx

    solver = dfx.Tsit5() if config.integrator == "tsit5" else dfx.Dopri8()
    term = dfx.ODETerm(lambda s, y, args: _interval_rhs(s, y, u_cmd, w0, params))
    sol = dfx.diffeqsolve(
        term,
        solver,
        0.0,
        dt,
        dt / 2,
        x,
        stepsize_controller=dfx.PIDController(rtol=config.rtol, atol=config.atol),
        saveat=dfx.SaveAt(t1=True),
        max_steps=4096,
    )
    return sol.ys[-1]


def simulate(
    key: PRNGKeyArray,
    params: QuadParams | None = None,
    config: FlightConfig | None = None,
    controller: Callable | None = None,
) -> Flight:
    """Simulate one closed-loop flight with excitation (jittable, vmappable).

    Args:
        key: PRNG key for the excitation (phases, PRBS levels).
        params: the plant (default :func:`rolling_spider`, no hidden effects). The controller
            uses its mass, inertia and gravity only: hidden effects are unknown to it.
        config: scenario, controller and integrator (default :class:`FlightConfig`).
        controller: optional ``controller(t, x) -> beta`` (4,) run at every sample instead of
            the built-in PD take-off controller (e.g. an LQR ``trim - K (x - x_ref(t))``). The
            excitation is added to its output, then the rotor-speed limits apply.

    Returns:
        A :class:`~sindyjax.data.Flight` with ``t (m,)``, ``x (m, 12)``, the held commanded
        ``beta (m, 4)``, commanded rotor speeds ``u (m, 4)`` and the exact derivatives
        ``dx (m, 12)`` (right-hand side at each sample with that sample's input; with a motor
        lag, with the produced rotor speeds).
    """
    params = QuadParams() if params is None else params
    config = FlightConfig() if config is None else config
    m = config.n_samples
    t = jnp.arange(m) * config.dt
    delta = excitation_signal(key, t, config.excitation, params)
    mix = mixer_matrix(params)
    w_init = beta_to_rotor_speeds(hover_input(params), params)

    def step(carry, inp):
        x, w = carry
        tk, dk = inp
        if controller is None:
            beta_des = _controller(tk, x, config, params) + dk
        else:
            beta_des = jnp.asarray(controller(tk, x)) + dk
        u_cmd = beta_to_rotor_speeds(beta_des, params)
        beta_cmd = mix @ (u_cmd**2)
        w_now = jnp.where(params.effects.motor_lag > 0, w, u_cmd)
        dx = _plant_rhs(x, mix @ (w_now**2), params, w_now)
        if config.integrator == "rk4":
            x_next = _step_rk4(x, u_cmd, w_now, params, config.dt, config.substeps)
        else:
            x_next = _step_diffrax(x, u_cmd, w_now, params, config.dt, config)
        w_next = _produced_speeds(u_cmd, w_now, params.effects.motor_lag, config.dt)
        return (x_next, w_next), (x, beta_cmd, u_cmd, dx)

    _, (xs, betas, us, dxs) = jax.lax.scan(step, (config.x0, w_init), (t, delta))
    return Flight(t=t, x=xs, beta=betas, u=us, dx=dxs)


def simulate_batch(
    keys: PRNGKeyArray,
    params: QuadParams | None = None,
    config: FlightConfig | None = None,
    *,
    params_axis: int | None = None,
    config_axis: int | None = None,
) -> Flight:
    """Simulate a batch of flights in one vmapped, jitted call.

    Args:
        keys: ``(b,)`` PRNG keys (e.g. ``jax.random.split(key, b)``), one per flight.
        params: plant parameters, shared or (with ``params_axis=0``) batched: build a batched
            :class:`QuadParams` with ``jax.vmap`` or ``jax.tree.map(jnp.stack, ...)``.
        config: flight configuration, shared or (with ``config_axis=0``) batched in its array
            fields (excitation amplitudes and kind, gains, altitude...).
        params_axis, config_axis: ``None`` (shared) or ``0`` (batched).

    Returns:
        A :class:`~sindyjax.data.Flight` whose arrays have a leading batch axis ``b``; flight
        ``i`` equals ``simulate(keys[i], params_i, config_i)``.
    """
    params = QuadParams() if params is None else params
    config = FlightConfig() if config is None else config
    return _simulate_batch(keys, params, config, params_axis, config_axis)


@eqx.filter_jit
def _simulate_batch(keys, params, config, params_axis, config_axis):
    return eqx.filter_vmap(simulate, in_axes=(0, params_axis, config_axis))(keys, params, config)
