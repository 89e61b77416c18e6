"""The flight container shared by the simulator, the log loaders and every fitting routine."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._typing import Array, Float, PRNGKeyArray

__all__ = ["Flight", "add_noise"]


class Flight(eqx.Module):
    """One flight (or, with a leading batch axis on every array, a batch of flights).

    Attributes:
        t: sample times ``(m,)`` in s, strictly increasing.
        x: states ``(m, n)`` (the quadcopter's x1..x12 in SI units, radians, NED).
        beta: inputs ``(m, p)`` held from each sample to the next (the quadcopter's
            beta1..beta4: body-z force in N, negative when thrusting up, and torques in N m).
            ``None`` for a log of what a real vehicle records (motor commands or rotor speeds,
            no body forces): identify such a flight with :func:`sindyjax.fit_motors`.
        u: rotor speeds ``(m, 4)`` in rad/s, or ``None`` when not logged.
        dx: derivatives ``(m, n)``, or ``None`` when not logged. For a simulated flight these are
            the exact right-hand side at each sample with that sample's (held) input.
        command: motor commands ``(m, 4)`` held from each sample to the next, or ``None``.
        command_unit: what ``command`` holds: ``"normalised"`` (0..1, PX4's
            ``actuator_motors``) or ``"pwm"`` (pulse width, PX4's ``actuator_outputs`` in us).
    """

    t: Float[Array, " m"]
    x: Float[Array, "m n"]
    beta: Float[Array, "m p"] | None
    u: Float[Array, "m 4"] | None = None
    dx: Float[Array, "m n"] | None = None
    command: Float[Array, "m 4"] | None = None
    command_unit: str | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.command_unit not in (None, "normalised", "pwm"):
            raise ValueError(
                "command_unit must be 'normalised' (0..1) or 'pwm' (us); got "
                f"{self.command_unit!r}."
            )
        if (self.command is None) != (self.command_unit is None):
            raise ValueError("pass command= and command_unit= together.")

    @property
    def n_samples(self) -> int:
        """Number of samples ``m``."""
        return self.t.shape[-1]

    def __getitem__(self, index) -> Flight:
        """Flight ``index`` of a batch (``jax.tree`` indexing of the leading axis)."""
        return jax.tree_util.tree_map(lambda a: a[index], self)


def _channel_std(a: Float[Array, "m k"]) -> Float[Array, " k"]:
    return jnp.std(a, axis=0)


def add_noise(
    key: PRNGKeyArray,
    flight: Flight,
    state: float = 0.0,
    derivative: float = 0.0,
    inputs: float = 0.0,
) -> Flight:
    """Gaussian measurement noise relative to each channel's standard deviation.

    Channel ``j`` of the states gets i.i.d. noise of standard deviation
    ``state * std_t(x[:, j])`` over the flight, and likewise for the derivatives and inputs. A
    constant channel (zero standard deviation) stays noise-free.

    Args:
        key: a JAX PRNG key; the same key gives the same noise.
        flight: a single flight (use ``jax.vmap`` for a batch).
        state: relative state noise (``0.01`` is 1%).
        derivative: relative derivative noise (needs ``flight.dx``).
        inputs: relative input noise on ``beta``.

    Returns:
        A new :class:`Flight`; ``t`` and ``u`` are unchanged.

    Raises:
        ValueError: for a negative level, or derivative noise on a flight without ``dx``.
    """
    for name, level in (("state", state), ("derivative", derivative), ("inputs", inputs)):
        if not isinstance(level, jax.core.Tracer) and float(level) < 0:
            raise ValueError(f"{name} noise level must be non-negative; got {level}.")
    if flight.dx is None and not (
        not isinstance(derivative, jax.core.Tracer) and float(derivative) == 0.0
    ):
        raise ValueError("derivative noise requested but the flight has no derivatives (dx).")
    kx, kd, kb = jax.random.split(key, 3)
    x = flight.x + state * _channel_std(flight.x) * jax.random.normal(kx, flight.x.shape)
    beta = flight.beta
    if beta is not None:
        beta = beta + inputs * _channel_std(beta) * jax.random.normal(kb, beta.shape)
    dx = flight.dx
    if dx is not None:
        dx = dx + derivative * _channel_std(dx) * jax.random.normal(kd, dx.shape)
    return Flight(flight.t, x, beta, flight.u, dx, flight.command, flight.command_unit)
