"""A real Crazyflie 2.0 flight log flown with direct motor PWM commands.

Source: Lambert et al., "Low-Level Control of a Quadrotor with Deep Model-Based Reinforcement
Learning" (RA-L 2019), public repository ``natolambert/dynamicslearn``, file
``ex_data/SAS/cf.csv``, MIT licence (``LICENSE.crazyflie`` beside this module; keep it with the
data). Shipped unchanged as ``cf.csv.gz`` (sha256 of the CSV:
bfbc2d8fc11b90097257fc3b97bdaf739f532a25a00d1dedcc8361825671a084).

Structure checked on the file. The 3,812 rows are not one trajectory: they are many short
flights concatenated. Within a flight the state logged as "next" (``*_1fx``) in one row is the
state (``*_0tx``) of the next row; where it is not, a new flight starts. That gives 289 flights
of 1 to a few dozen rows. (The history stacks are less regular: ``*_1tx``/``m*pwm_1tu`` repeat
the current row, and ``m*pwm_2tu`` equals the previous row's command in 2,858 of the 3,523
within-flight steps. The change column ``*_0dx`` is the difference of the logged states,
``*_1fx - *_0tx``, in 81% of the rows; in the other 19%, rows with longer logged steps
(median 50 ms against 40 ms), it is not: a regression on ``*_0dx`` explains 0.03-0.06 more of
its target than one on the states' own difference, which is what the general path fits.)
The ``timesteps`` column (median 40 ms) is only believed to be the sample interval; a fit of
the one-step change on ``dt``-scaled regressors explains less of it than one on unscaled
regressors, so the identification here models the change per logged step.
"""

from __future__ import annotations

import csv
import gzip
import io
from importlib import resources

import equinox as eqx
import numpy as np

from .._typing import Bool, Float, Int

__all__ = [
    "CRAZYFLIE_MIXER_SIGNS_FRD",
    "CRAZYFLIE_PUBLISHED",
    "PREVIOUS_COMMAND_CANDIDATES",
    "RATE_CANDIDATES",
    "CrazyflieLog",
    "crazyflie",
    "crazyflie_flights",
    "crazyflie_inertia_ratios",
    "crazyflie_mixing_signs",
    "crazyflie_rate_mask",
    "crazyflie_rate_regression",
]

#: Published Crazyflie 2.0 figures (Förster 2015 system-identification thesis, as copied in
#: public simulators).
CRAZYFLIE_PUBLISHED = {
    "mass_kg": (0.027, 0.034),
    "inertia_kg_m2": (16.6e-6, 16.6e-6, 29.3e-6),
    "arm_m": 0.046,
    "thrust_N_of_pwm": (2.130295e-11, 1.032633e-6, 5.48456e-4),
    "torque_per_thrust_m": 0.005964552,
}

_DEG = np.pi / 180.0
_STATE_KEYS = ("omegax", "omegay", "omegaz", "pitch", "roll", "yaw")


class CrazyflieLog(eqx.Module):
    """The Crazyflie log, one row per logged step (NumPy arrays, SI units).

    Attributes:
        omega: body rates ``(m, 3)`` (gyro x, y, z = roll, pitch, yaw rate ``p, q, r``) in
            rad/s at step t (the file's deg/s, quantised in steps of about 0.704 deg/s).
        euler: Euler angles ``(m, 3)`` (roll, pitch, yaw) in rad at step t.
        accel: accelerometer ``(m, 3)`` in m/s^2 (z reads about +9.8 at rest).
        pwm: motor commands ``(m, 4)`` (m1..m4, 0-65535) applied at step t.
        pwm_prev: the file's previous-command column ``m*pwm_2tu`` ``(m, 4)``.
        d_omega: the file's change of ``omega`` from step t to t+1 ``(m, 3)`` in rad/s
            (``*_0dx``; ``omega_next - omega`` in 81% of the rows, not in the others).
        d_euler: change of ``euler`` ``(m, 3)`` in rad.
        omega_next, euler_next: the states logged for step t+1 (``*_1fx``).
        dt: the ``timesteps`` column in s (believed to be the sample interval).
        vbat: battery voltage in V.
        flight: flight index ``(m,)`` of each row (0..n_flights-1, in file order).
    """

    omega: Float[np.ndarray, "m 3"]
    euler: Float[np.ndarray, "m 3"]
    accel: Float[np.ndarray, "m 3"]
    pwm: Float[np.ndarray, "m 4"]
    pwm_prev: Float[np.ndarray, "m 4"]
    d_omega: Float[np.ndarray, "m 3"]
    d_euler: Float[np.ndarray, "m 3"]
    omega_next: Float[np.ndarray, "m 3"]
    euler_next: Float[np.ndarray, "m 3"]
    dt: Float[np.ndarray, " m"]
    vbat: Float[np.ndarray, " m"]
    flight: Int[np.ndarray, " m"]

    @property
    def n_rows(self) -> int:
        """Number of rows ``m``."""
        return int(self.dt.shape[0])

    @property
    def n_flights(self) -> int:
        """Number of flights detected."""
        return int(self.flight.max()) + 1

    @property
    def flight_starts(self) -> np.ndarray:
        """Row index where each flight starts."""
        return np.flatnonzero(np.r_[True, np.diff(self.flight) != 0])

    def split(self, held_out: float = 0.3) -> tuple[Bool[np.ndarray, " m"], Bool[np.ndarray, " m"]]:
        """Row masks ``(train, test)``: the last ``held_out`` fraction of flights is held out.

        Whole flights go to one side, so no held-out row is a neighbour of a training row.

        Raises:
            ValueError: unless ``0 < held_out < 1``.
        """
        if not 0 < held_out < 1:
            raise ValueError(f"held_out must be a fraction in (0, 1); got {held_out}.")
        first_test = int(round((1 - held_out) * self.n_flights))
        test = self.flight >= first_test
        return ~test, test


def _read_raw() -> tuple[list[str], np.ndarray]:
    data = resources.files(__package__).joinpath("cf.csv.gz").read_bytes()
    text = gzip.decompress(data).decode()
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], np.asarray(rows[1:], dtype=float)


def crazyflie() -> CrazyflieLog:
    """Load the real Crazyflie 2.0 log shipped with sindyjax (see the module docstring).

    Returns:
        A :class:`CrazyflieLog` (3,812 rows, 289 flights).
    """
    header, a = _read_raw()
    idx = {name: i for i, name in enumerate(header)}

    def cols(names, scale=1.0):
        return np.stack([a[:, idx[n]] for n in names], axis=1) * scale

    rates = [f"omega{k}" for k in "xyz"]
    angles = ["roll", "pitch", "yaw"]
    nxt = np.stack([a[:, idx[f"{k}_1fx"]] for k in _STATE_KEYS], axis=1)
    cur = np.stack([a[:, idx[f"{k}_0tx"]] for k in _STATE_KEYS], axis=1)
    same = np.all(np.isclose(cur[1:], nxt[:-1], rtol=1e-9, atol=1e-9), axis=1)
    flight = np.concatenate([[0], np.cumsum(~same)]).astype(int)
    return CrazyflieLog(
        omega=cols([f"{k}_0tx" for k in rates], _DEG),
        euler=cols([f"{k}_0tx" for k in angles], _DEG),
        accel=cols(["linax_0tx", "linay_0tx", "linyz_0tx"]),
        pwm=cols([f"m{k}pwm_0tu" for k in range(1, 5)]),
        pwm_prev=cols([f"m{k}pwm_2tu" for k in range(1, 5)]),
        d_omega=cols([f"{k}_0dx" for k in rates], _DEG),
        d_euler=cols([f"{k}_0dx" for k in angles], _DEG),
        omega_next=cols([f"{k}_1fx" for k in rates], _DEG),
        euler_next=cols([f"{k}_1fx" for k in angles], _DEG),
        dt=a[:, idx["timesteps"]] / 1000.0,
        vbat=a[:, idx["vbat"]] / 1000.0,
        flight=flight,
    )


#: Candidates of :func:`crazyflie_rate_regression`: the analogue of the paper's library for
#: eqs 10-12 with the torques replaced by the four squared (normalised) PWM commands.
RATE_CANDIDATES = ("1", "m1^2", "m2^2", "m3^2", "m4^2", "p", "q", "r", "q r", "p r", "p q")
#: The four extra candidates with ``previous_command=True``: the previous step's squared PWM.
PREVIOUS_COMMAND_CANDIDATES = ("m1^2[t-1]", "m2^2[t-1]", "m3^2[t-1]", "m4^2[t-1]")


def crazyflie_rate_regression(
    log: CrazyflieLog,
    rows: Bool[np.ndarray, " m"] | None = None,
    *,
    previous_command: bool = False,
) -> tuple[Float[np.ndarray, "k q"], Float[np.ndarray, "k 3"]]:
    """One-step regression of the angular-rate dynamics: ``d_omega ~= A @ Xi``.

    The integral form with the command held over the logged step: the change of ``(p, q, r)``
    over one step against the candidates :data:`RATE_CANDIDATES` at the step's start, PWM
    normalised by 65535. Coefficients are per logged step (about 40 ms).

    Args:
        log: the :class:`CrazyflieLog`.
        rows: optional boolean row mask (e.g. from :meth:`CrazyflieLog.split`).
        previous_command: append the previous step's squared commands
            (:data:`PREVIOUS_COMMAND_CANDIDATES`, from the file's ``m*pwm_2tu``): motors and
            propellers do not reach a new command within one step.

    Returns:
        ``(A (k, 11), b (k, 3))``, or ``A (k, 15)`` with ``previous_command``.
    """
    sel = np.ones(log.n_rows, bool) if rows is None else np.asarray(rows, bool)
    w = log.omega[sel]
    pwm2 = (log.pwm[sel] / 65535.0) ** 2
    p, q, r = w.T
    a = np.column_stack([np.ones(len(p)), pwm2, p, q, r, q * r, p * r, p * q])
    if previous_command:
        a = np.column_stack([a, (log.pwm_prev[sel] / 65535.0) ** 2])
    return a, log.d_omega[sel]


def crazyflie_rate_mask(
    rate_terms: bool = False, previous_command: bool = False
) -> Bool[np.ndarray, "q 3"]:
    """Template of eqs 10-12 over :data:`RATE_CANDIDATES`.

    Each rate equation gets the four squared PWM commands (per-motor coefficients unknown) and
    its gyroscopic product (``q r``, ``p r``, ``p q``). With ``rate_terms=True`` each also gets
    its own rate (``p``, ``q``, ``r``), the term the unmasked fit shows eqs 10-12 to lack; with
    ``previous_command=True`` (15 rows, to match :func:`crazyflie_rate_regression`) each also
    gets the four previous squared commands (motor lag, rotor-acceleration reaction torque).
    """
    mask = np.zeros((15 if previous_command else 11, 3), bool)
    mask[1:5, :] = True
    mask[8, 0] = mask[9, 1] = mask[10, 2] = True
    if rate_terms:
        mask[5, 0] = mask[6, 1] = mask[7, 2] = True
    if previous_command:
        mask[11:15, :] = True
    return mask


def crazyflie_mixing_signs(xi: Float[np.ndarray, "q 3"]) -> dict[str, list[int]]:
    """Signs of the per-motor PWM coefficients in the roll, pitch and yaw equations.

    The Crazyflie's X layout predicts roll ``[-1, -1, +1, +1]``, pitch ``[-1, +1, +1, -1]``,
    yaw ``[-1, +1, -1, +1]``.
    """
    xi = np.asarray(xi)
    return {
        axis: [int(s) for s in np.sign(xi[1:5, j])]
        for j, axis in enumerate(("roll", "pitch", "yaw"))
    }


def crazyflie_inertia_ratios(xi: Float[np.ndarray, "q 3"], dt: float = 0.04) -> dict:
    """Inertia ratios implied by identified rate-equation coefficients, next to the published.

    From the control effectiveness (robust): with arm ``l``, the roll and pitch torques of a
    motor are ``(l / sqrt 2) T`` and the yaw torque ``c T`` (``c`` = torque per thrust, published
    0.005964552 m), so ``Iyy / Ixx = mean|roll coef| / mean|pitch coef|`` and
    ``Izz / Ixx = (c sqrt 2 / l) mean|roll coef| / mean|yaw coef|``. From the gyroscopic
    products (coefficients per step divided by ``dt``): ``(Iyy - Izz) / Ixx`` etc.

    Use the fit of eqs 10-12 alone: with ``previous_command`` the torque splits between the two
    command columns (for yaw with opposite signs) and these formulas no longer apply.

    Returns:
        ``{"Iyy/Ixx", "Izz/Ixx", "(Iyy-Izz)/Ixx", "(Izz-Ixx)/Iyy", "(Ixx-Iyy)/Izz"}``, each
        ``{"identified", "published"}``.
    """
    xi = np.asarray(xi)
    roll, pitch, yaw = (np.mean(np.abs(xi[1:5, j])) for j in range(3))
    pub = CRAZYFLIE_PUBLISHED
    ixx, iyy, izz = pub["inertia_kg_m2"]
    moment_arm = pub["arm_m"] / np.sqrt(2.0)
    c = pub["torque_per_thrust_m"]
    return {
        "Iyy/Ixx": {"identified": float(roll / pitch), "published": iyy / ixx},
        "Izz/Ixx": {"identified": float(c / moment_arm * roll / yaw), "published": izz / ixx},
        "(Iyy-Izz)/Ixx": {"identified": float(xi[8, 0] / dt), "published": (iyy - izz) / ixx},
        "(Izz-Ixx)/Iyy": {"identified": float(xi[9, 1] / dt), "published": (izz - ixx) / iyy},
        "(Ixx-Iyy)/Izz": {"identified": float(xi[10, 2] / dt), "published": (ixx - iyy) / izz},
    }


#: The Crazyflie 2.0's X layout in the paper's body frame (FRD), motors M1 (front right), M2
#: (back right), M3 (back left), M4 (front left): the sign of each motor's roll, pitch and
#: yaw torque. (In the log's own FLU frame the pitch and yaw rows flip.)
CRAZYFLIE_MIXER_SIGNS_FRD = {
    "roll": [-1, -1, 1, 1],
    "pitch": [1, -1, -1, 1],
    "yaw": [1, -1, 1, -1],
}


def crazyflie_flights(log: CrazyflieLog | None = None, rows=None) -> list:
    """The log's flights as :class:`~sindyjax.Flight` objects in the paper's convention.

    Each flight of ``n`` rows becomes ``n + 1`` samples: the ``n`` logged states and the last
    row's logged next state, so every row's step is one held-input interval (the same data
    as :func:`crazyflie_rate_regression`). States in the paper's order and frame (NED/FRD,
    from the log's FLU body frame: pitch, yaw and their rates change sign): ``x4`` yaw,
    ``x5`` pitch, ``x6`` roll, ``x10..x12`` body rates; position and velocity are not logged
    and are zero (fit with ``rates_only=True``). Motor commands are the PWM over its full
    scale, ``pwm / 65535`` in ``0..1`` (``command_unit="normalised"``). Time is uniform at
    the median logged step (40 ms): the ``timesteps`` column is not a reliable clock
    (module docstring).

    Args:
        log: the :class:`CrazyflieLog` (default: :func:`crazyflie`).
        rows: optional boolean row mask (e.g. from :meth:`CrazyflieLog.split`); whole
            flights are kept or dropped by their first row.

    Returns:
        A list of flights (289 for the whole log).
    """
    from ..data import Flight

    log = crazyflie() if log is None else log
    keep = np.ones(log.n_rows, bool) if rows is None else np.asarray(rows, bool)
    step = float(np.median(log.dt))
    starts = list(log.flight_starts) + [log.n_rows]
    flights = []
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        if not keep[a]:
            continue
        euler = np.vstack([log.euler[a:b], log.euler_next[b - 1 : b]])
        omega = np.vstack([log.omega[a:b], log.omega_next[b - 1 : b]])
        x = np.zeros((b - a + 1, 12))
        x[:, 3], x[:, 4], x[:, 5] = -euler[:, 2], -euler[:, 1], euler[:, 0]
        x[:, 9], x[:, 10], x[:, 11] = omega[:, 0], -omega[:, 1], -omega[:, 2]
        command = np.vstack([log.pwm[a:b], log.pwm[b - 1 : b]]) / 65535.0
        t = step * np.arange(b - a + 1)
        flights.append(Flight(t, x, None, command=command, command_unit="normalised"))
    return flights
