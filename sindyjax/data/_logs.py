"""Flight logs: the one CSV schema (and NPZ) used by every sindyjax command.

Schema: a header row, then one row per sample. Required columns ``t``, ``x1``..``x12`` and the
inputs: ``beta1``..``beta4`` (body force and torques), or, for what a real vehicle logs, one
motor group: ``u1``..``u4`` (rotor speeds, rad/s), ``cmd1``..``cmd4`` (normalised motor
commands 0..1) or ``pwm1``..``pwm4`` (PWM, us). Optional ``dx1``..``dx12`` (measured
derivatives). Any column order; extra columns are ignored. SI units, radians, NED axes (z
down), ``beta1`` the body-z force (negative when thrusting up, hover ``-m g``).

An attitude-and-rate log (an IMU or flight-controller log without position and velocity) is
read with ``rates_only=True``: then only ``t``, the body rates ``x10``..``x12`` and a motor
group are required, and positions ``x1``..``x3``, attitude ``x4``..``x6`` (or ``qw``..``qz``)
and velocities ``x7``..``x9`` that are not logged are zero. Such a flight is for the rate
equations alone (:func:`sindyjax.fit_motors` with ``rates_only=True``).
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._flight import Flight

__all__ = [
    "ANGLE_UNITS",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "TIME_UNITS",
    "Sampling",
    "flight_columns",
    "is_ulog",
    "load_flight",
    "sampling",
    "save_flight",
]

#: unit of the ``t`` column -> factor to seconds.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
#: unit of the angles (x4..x6) and angular rates (x10..x12) -> factor to radians.
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}
#: columns in angle units: yaw, pitch, roll and the body rates, and their derivatives.
ANGLE_COLS = ("x4", "x5", "x6", "x10", "x11", "x12", "dx4", "dx5", "dx6", "dx10", "dx11", "dx12")
# Beyond these (radians) an angle is not the schema's ZYX Euler angle: pitch lies in
# [-pi/2, pi/2] and roll in [-pi, pi]; a little slack for estimator overshoot at the wrap.
_PITCH_MAX = np.pi / 2 + 0.05
_ROLL_MAX = np.pi + 0.05

STATE_COLS = tuple(f"x{i}" for i in range(1, 13))
BETA_COLS = tuple(f"beta{i}" for i in range(1, 5))
U_COLS = tuple(f"u{i}" for i in range(1, 5))
CMD_COLS = tuple(f"cmd{i}" for i in range(1, 5))
PWM_COLS = tuple(f"pwm{i}" for i in range(1, 5))
DX_COLS = tuple(f"dx{i}" for i in range(1, 13))
#: attitude as a unit quaternion (w, x, y, z), body to world, in place of x4..x6.
QUAT_COLS = ("qw", "qx", "qy", "qz")
#: axes conventions of a log: the schema's NED world / FRD body, or ENU / FLU (ROS, most
#: motion-capture exports).
FRAMES = ("ned", "enu")
REQUIRED_COLUMNS = ("t",) + STATE_COLS + BETA_COLS
#: the state groups a rates-only log may leave out (each whole or not at all).
POSITION_COLS, EULER_COLS, VELOCITY_COLS = STATE_COLS[:3], STATE_COLS[3:6], STATE_COLS[6:9]
RATE_COLS = STATE_COLS[9:]
#: a log without beta needs one of these motor groups.
MOTOR_COLUMNS = U_COLS + CMD_COLS + PWM_COLS
OPTIONAL_COLUMNS = U_COLS + CMD_COLS + PWM_COLS + DX_COLS + QUAT_COLS
# ENU -> NED swaps the horizontal axes and flips the vertical; FLU -> FRD flips y and z.
_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def flight_columns(flight: Flight) -> dict[str, np.ndarray]:
    """The flight as a mapping from schema column names to 1-D NumPy arrays."""
    cols = {"t": np.asarray(flight.t)}
    x = np.asarray(flight.x)
    b = np.zeros((x.shape[0], 4)) if flight.beta is None else np.asarray(flight.beta)
    if x.ndim != 2 or x.shape[1] != 12 or b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(
            "the log schema is for one quadcopter flight: x must be (m, 12) and beta (m, 4); "
            f"got {x.shape} and {b.shape} (index a batch with flight[i] first)."
        )
    cols.update({c: x[:, i] for i, c in enumerate(STATE_COLS)})
    if flight.beta is not None:
        cols.update({c: b[:, i] for i, c in enumerate(BETA_COLS)})
    if flight.u is not None:
        cols.update({c: np.asarray(flight.u)[:, i] for i, c in enumerate(U_COLS)})
    if flight.command is not None:
        group = CMD_COLS if flight.command_unit == "normalised" else PWM_COLS
        cols.update({c: np.asarray(flight.command)[:, i] for i, c in enumerate(group)})
    if flight.dx is not None:
        cols.update({c: np.asarray(flight.dx)[:, i] for i, c in enumerate(DX_COLS)})
    return cols


def save_flight(path: str | os.PathLike, flight: Flight) -> None:
    """Write a flight in the log schema: ``.csv`` (header row) or ``.npz`` (one array a column)."""
    path = Path(path)
    cols = flight_columns(flight)
    if path.suffix.lower() == ".npz":
        np.savez(path, **cols)
        return
    names = list(cols)
    data = np.column_stack([cols[n] for n in names])
    with open(path, "w", newline="") as fh:
        fh.write(",".join(names) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.17g")


def _delimiter(first_line: str) -> str:
    """The field separator of the header: ``,`` unless it has none and ``;``/tab/space has."""
    if "," in first_line:
        return ","
    for sep in (";", "\t", "|"):
        if sep in first_line:
            return sep
    return " " if len(first_line.split()) > 1 else ","


#: what :func:`load_flight` reads, for the error on any other file.
_FORMATS = (
    "sindyjax reads flight logs in its schema as text CSV (fields separated by , ; tab or "
    "spaces; a .csv or any other name) or NumPy .npz, and PX4 ULog files"
)
_ULOG_MAGIC = b"ULog\x01\x12\x35"


def is_ulog(path: str | os.PathLike) -> bool:
    """Whether the file starts with the PX4 ULog header."""
    with open(path, "rb") as fh:
        return fh.read(7) == _ULOG_MAGIC


def _read_text(path: Path) -> str:
    """The file as text, or a ValueError that says what the file looks like instead."""
    raw = path.read_bytes()
    if raw[:4] == b"PK\x03\x04":
        raise ValueError(
            f"{path}: this is a zip archive; a NumPy .npz log must have the suffix .npz."
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{path}: not a text file (byte {exc.start} is not UTF-8: binary data). {_FORMATS}."
        ) from None
    if "\x00" in text[:4096]:
        raise ValueError(f"{path}: not a text file (NUL bytes: binary data). {_FORMATS}.")
    return text


def _rename(path, header: list[str], columns) -> list[str]:
    """The header with the file's column names replaced by the schema names they map to."""
    if not columns:
        return header
    schema = set(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
    out = list(header)
    for key, name in columns.items():
        if key not in schema:
            raise ValueError(
                f"columns: {key!r} is not a schema column (t, x1..x12, beta1..beta4, u1..u4, "
                "cmd1..cmd4, pwm1..pwm4, dx1..dx12, qw qx qy qz)."
            )
        if name not in header:
            close = _suggest_any(name, header)
            raise ValueError(f"{path}: columns maps {key!r} to {name!r}, not in the header{close}.")
        if key in header and key != name:
            raise ValueError(
                f"{path}: columns maps {key!r} to {name!r}, but the file has a {key!r} column "
                "too: map one of them."
            )
        out[header.index(name)] = key
    return out


def _suggest_any(name: str, header: list[str]) -> str:
    scored = sorted((_edit_distance(name.lower(), h.strip().lower()), h) for h in header)
    if scored and scored[0][0] <= 2:
        return f" (did you mean {scored[0][1]!r}?)"
    return f" (columns: {', '.join(header[:30])})"


def _read_csv(path: Path, columns=None) -> tuple[dict[str, np.ndarray], list[str]]:
    text = _read_text(path)
    sep = _delimiter(text.split("\n", 1)[0])
    if sep == " ":
        text = "\n".join(",".join(line.split()) for line in text.splitlines())
        sep = ","
    reader = csv.reader(io.StringIO(text), delimiter=sep)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ValueError(f"{path}: the file is empty; expected a header row.") from None
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise ValueError(f"{path}: duplicated column(s) {dup} in the header.")
    original = header
    header = _rename(path, header, columns)
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ValueError(
                f"{path}, line {lineno}: {len(row)} fields but the header has {len(header)}."
            )
        rows.append(row)
    if not rows:
        raise ValueError(f"{path}: no data rows after the header.")
    cols = {}
    for j, name in enumerate(header):
        if name not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            continue
        vals = np.empty(len(rows))
        for i, row in enumerate(rows):
            try:
                vals[i] = float(row[j])
            except ValueError:
                raise ValueError(
                    f"{path}: column {name!r}, data row {i + 1} (line {i + 2}): "
                    f"{row[j]!r} is not a number."
                ) from None
        cols[name] = vals
    return cols, original


def _edit_distance(a: str, b: str) -> int:
    """Optimal-string-alignment distance: insertions, deletions, substitutions and swaps of
    two neighbouring characters each cost 1 (``beat1`` -> ``beta1`` is 1)."""
    d = [[i + j if i * j == 0 else 0 for j in range(len(b) + 1)] for i in range(len(a) + 1)]
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            d[i][j] = min(
                d[i - 1][j] + 1, d[i][j - 1] + 1, d[i - 1][j - 1] + (a[i - 1] != b[j - 1])
            )
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                d[i][j] = min(d[i][j], d[i - 2][j - 2] + 1)
    return d[len(a)][len(b)]


def _suggest(missing: str, present: list[str]) -> str:
    """A rename hint: the closest header name that is not itself a schema column, by edit
    distance on the whole (case-folded, stripped) name, at most 2 edits and less than half of
    the name."""
    schema = set(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
    unknown = [p for p in present if p not in schema]
    scored = sorted((_edit_distance(missing, p.strip().lower()), p) for p in unknown)
    if scored and scored[0][0] <= min(2, (len(missing) - 1) // 2 + 1):
        return f" (found {scored[0][1]!r}: rename it to {missing!r})"
    return ""


@dataclass(frozen=True)
class Sampling:
    """How a log was sampled (from its ``t`` column, in s).

    Attributes:
        median_dt: median step (s).
        spread: standard deviation of the steps relative to ``median_dt`` (0 for a uniform
            grid up to rounding).
        ratio: largest step over the smallest.
        largest: the largest step (s).
        largest_at: the time (s) at which the largest step starts.
    """

    median_dt: float
    spread: float
    ratio: float
    largest: float
    largest_at: float

    @property
    def uniform(self) -> bool:
        """Steps equal to 1e-6 relative (what the spectral method needs)."""
        return self.spread <= 1e-6 and self.ratio <= 1 + 1e-5

    def describe(self) -> str:
        """One line with the numbers (ms)."""
        return (
            f"median step {1e3 * self.median_dt:.4g} ms, spread {100 * self.spread:.3g}% "
            f"(std {1e3 * self.spread * self.median_dt:.3g} ms), largest/smallest step "
            f"{self.ratio:.3g}"
        )


def sampling(t) -> Sampling:
    """The :class:`Sampling` of strictly increasing times ``t`` (s)."""
    t = np.asarray(t, dtype=float)
    dt = np.diff(t)
    med = float(np.median(dt))
    k = int(np.argmax(dt))
    return Sampling(
        median_dt=med,
        spread=float(np.std(dt) / med),
        ratio=float(dt.max() / dt.min()),
        largest=float(dt[k]),
        largest_at=float(t[k]),
    )


def _check_conventions(path, cols: dict[str, np.ndarray], angles: str) -> None:
    """ValueErrors for the signatures of a log written in another convention."""
    hint = (
        "are the angles in degrees? pass angles='deg' (--angles deg)"
        if angles == "rad"
        else "they were read as degrees (angles='deg'); check the export"
    )
    for name, label, bound in (("x5", "pitch", _PITCH_MAX), ("x6", "roll", _ROLL_MAX)):
        i = int(np.argmax(np.abs(cols[name])))
        if abs(cols[name][i]) > bound:
            raise ValueError(
                f"{path}: {label} {name} reaches {cols[name][i]:.4g} rad at data row {i + 1}, "
                f"beyond the +-{bound - 0.05:.4g} of the schema's ZYX Euler angles: {hint}."
            )
    if "cmd1" in cols:
        cmd = np.column_stack([cols[c] for c in CMD_COLS])
        if cmd.min() < -0.05 or cmd.max() > 1.05:
            raise ValueError(
                f"{path}: the normalised motor commands cmd1..cmd4 span {cmd.min():.4g}.."
                f"{cmd.max():.4g}, outside 0..1; PWM in us belongs in pwm1..pwm4."
            )
    if "pwm1" in cols:
        pwm = np.column_stack([cols[c] for c in PWM_COLS])
        if pwm.max() <= 1.05:
            raise ValueError(
                f"{path}: pwm1..pwm4 span {pwm.min():.4g}..{pwm.max():.4g}: these look like "
                "normalised commands (0..1); name them cmd1..cmd4."
            )
    if "u1" in cols and "beta1" not in cols:
        u = np.column_stack([cols[c] for c in U_COLS])
        med = float(np.median(u))
        if med < 20.0 or med > 5000.0:
            raise ValueError(
                f"{path}: rotor speeds u1..u4 have median {med:.4g}: in rad/s a rotor in "
                "flight turns about 300-3000 rad/s. Convert RPM with * 2 pi / 60; normalised "
                "commands belong in cmd1..cmd4."
            )
    if "beta1" not in cols:
        return
    beta1 = cols["beta1"]
    if np.median(beta1) > 0:
        raise ValueError(
            f"{path}: beta1 (the body-z force) has median {np.median(beta1):.4g} > 0; in the "
            "schema's NED/FRD frame thrust up is negative (hover beta1 = -m g). Flip its sign "
            "if the log's z axis points up; motor PWM or normalised commands are not beta."
        )


def _rotation_zyx(psi, theta, phi) -> np.ndarray:
    """``R = Rz(psi) Ry(theta) Rx(phi)`` for each sample, ``(m, 3, 3)``."""
    cz, sz, cy, sy, cx, sx = (f(a) for a in (psi, theta, phi) for f in (np.cos, np.sin))
    r = np.empty(psi.shape + (3, 3))
    r[..., 0, :] = np.stack([cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx], -1)
    r[..., 1, :] = np.stack([sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx], -1)
    r[..., 2, :] = np.stack([-sy, cy * sx, cy * cx], -1)
    return r


def _rotation_quaternion(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _euler_of(r: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``(psi, theta, phi)`` of rotation matrices ``(m, 3, 3)``."""
    return np.column_stack(
        [
            np.arctan2(r[:, 1, 0], r[:, 0, 0]),
            -np.arcsin(np.clip(r[:, 2, 0], -1.0, 1.0)),
            np.arctan2(r[:, 2, 1], r[:, 2, 2]),
        ]
    )


def _attitude_and_axes(path, cols: dict[str, np.ndarray], frame: str) -> None:
    """Fill x4..x6 from a quaternion and convert an ENU/FLU log to NED/FRD, in place."""
    if "qw" in cols:
        have = [c for c in QUAT_COLS if c in cols]
        if len(have) != 4:
            raise ValueError(f"{path}: a quaternion needs qw, qx, qy, qz; got {have}.")
        if any(c in cols for c in ("x4", "x5", "x6")):
            raise ValueError(f"{path}: give the attitude as x4..x6 or as qw..qz, not both.")
        q = np.column_stack([cols[c] for c in QUAT_COLS])
        norm = np.linalg.norm(q, axis=1)
        i = int(np.argmax(np.abs(norm - 1.0)))
        if abs(norm[i] - 1.0) > 0.05:
            raise ValueError(
                f"{path}: the quaternion qw..qz has norm {norm[i]:.4g} at data row {i + 1}; "
                "a unit quaternion (w, x, y, z) is expected (is w last? map it with columns)."
            )
        rot = _rotation_quaternion(q)
    elif frame == "enu" and "x4" in cols:
        rot = _rotation_zyx(cols["x4"], cols["x5"], cols["x6"])
    elif frame == "enu":
        rot = None  # a rates-only log without attitude: rates and inputs are converted
    else:
        return
    if frame == "enu":
        if any(c in cols for c in DX_COLS):
            raise ValueError(
                f"{path}: frame='enu' converts states and inputs, not logged derivatives: drop "
                "dx1..dx12 (the integral form needs none)."
            )
        for a, b in ((0, 3), (6, 9)):
            if f"x{a + 1}" not in cols:
                continue
            v = np.column_stack([cols[f"x{i}"] for i in range(a + 1, b + 1)]) @ _ENU_TO_NED.T
            for j in range(3):
                cols[f"x{a + j + 1}"] = v[:, j]
        rot = None if rot is None else _ENU_TO_NED @ rot @ _FLU_TO_FRD
        rates = np.column_stack([cols[c] for c in ("x10", "x11", "x12")]) @ _FLU_TO_FRD
        cols["x10"], cols["x11"], cols["x12"] = rates.T
        if "beta1" in cols:
            cols["beta1"] = -cols["beta1"]
            cols["beta3"], cols["beta4"] = -cols["beta3"], -cols["beta4"]
    if rot is not None:
        cols["x4"], cols["x5"], cols["x6"] = _euler_of(rot).T


def _unlogged_states(path, cols: dict[str, np.ndarray], quaternion: bool) -> tuple[str, ...]:
    """The state columns a rates-only log does not give (filled with zeros after reading)."""
    if "beta1" in cols:
        raise ValueError(
            f"{path}: rates_only reads a motor-level log (u, cmd or pwm columns); a log with "
            "beta1..beta4 is fitted in full (drop rates_only / --rates-only)."
        )
    for name in RATE_COLS:
        if name not in cols:
            raise ValueError(
                f"{path}: required column {name!r} is missing{_suggest(name, list(cols))}: "
                "a rates-only log needs t, the body rates x10..x12 and the motor inputs."
            )
    unlogged = []
    for group, what in (
        (POSITION_COLS, "positions"),
        (EULER_COLS, "angles"),
        (VELOCITY_COLS, "velocities"),
    ):
        have = [c for c in group if c in cols]
        if group is EULER_COLS and quaternion:
            continue
        if have and len(have) != len(group):
            lacking = [c for c in group if c not in cols]
            raise ValueError(
                f"{path}: the {what} {lacking} are missing while {have} exist; give the "
                "group whole or leave it out."
            )
        if not have:
            unlogged.extend(group)
    return tuple(unlogged)


def load_flight(
    path: str | os.PathLike,
    time_unit: str = "s",
    angles: str = "rad",
    *,
    columns: dict[str, str] | None = None,
    frame: str = "ned",
    rates_only: bool = False,
) -> Flight:
    """Read a flight log: ``.csv`` or ``.npz`` in the sindyjax schema, or a PX4 ULog.

    A ULog file (recognised by its header, any name) is read by :func:`sindyjax.data.
    read_ulog` (needs ``pip install "sindyjax[px4]"``): the armed, airborne part, on one
    clock, as a motor-level flight; ``time_unit`` and ``angles`` do not apply to it.

    CSV fields may be separated by ``,`` (the schema), ``;``, tabs or spaces (detected from
    the header row).

    Args:
        path: the log file.
        time_unit: unit of the ``t`` column, ``"s"``, ``"ms"`` or ``"us"``; times are returned
            in seconds.
        angles: unit of the angles ``x4..x6`` (yaw, pitch, roll) and body rates ``x10..x12``
            (and their ``dx`` columns), ``"rad"`` or ``"deg"``; returned in radians.
        columns: schema name -> the file's column name, for a log in another naming, e.g.
            ``{"x1": "pos_x", "qw": "quat_w", "cmd1": "motor0"}``. Unmapped schema names are
            looked up as they are.
        frame: the log's axes: ``"ned"`` (the schema: NED world, FRD body) or ``"enu"`` (ROS
            and most motion-capture exports: ENU world, FLU body; yaw, pitch and roll ZYX in
            those axes). An ENU log is converted: positions and velocities ``(e, n, u) ->
            (n, e, d)``, attitude ``R_ned_frd = P R_enu_flu Q``, body rates ``(p, -q, -r)``,
            ``beta`` ``(-b1, b2, -b3, -b4)``.
        rates_only: read an attitude-and-rate log: only ``t``, ``x10..x12`` and the inputs
            are required; positions, attitude and velocities that are not logged (each group
            whole or not at all) are zero, so the flight serves the rate equations alone
            (:func:`sindyjax.fit_motors` with ``rates_only=True``, ``sindyjax fit
            --rates-only``), not a full fit or simulation.

    The attitude may be given as a quaternion ``qw, qx, qy, qz`` (Hamilton, body to world)
    instead of ``x4..x6``: it is converted to the schema's ZYX Euler angles.

    Returns:
        A :class:`Flight` (float64 NumPy-backed arrays; ``u``/``dx`` ``None`` if absent). A
        motor-level log (no ``beta`` columns) has ``beta`` ``None`` and its commands in
        ``command`` (``command_unit`` ``"normalised"`` or ``"pwm"``): identify it with
        :func:`sindyjax.fit_motors`.

    Raises:
        ValueError: naming the column (and row) for a missing or misnamed required column, a
            partial optional group (e.g. ``u1..u3`` without ``u4``), a non-numeric, NaN or
            infinite value, or times that are not strictly increasing; for a binary file (a
            PX4 ULog, say) or an unknown format; and for the signatures of a wrong convention:
            pitch ``x5`` beyond +-pi/2 or roll ``x6`` beyond +-pi (angles in degrees), or a
            body-z force ``beta1`` that is positive on average (thrust up is negative in the
            schema's NED frame; raw PWM or motor commands are not ``beta``).
        FileNotFoundError: if the file does not exist.
    """
    path = Path(path)
    if time_unit not in TIME_UNITS:
        raise ValueError(f"time_unit must be one of {', '.join(TIME_UNITS)}; got {time_unit!r}.")
    if angles not in ANGLE_UNITS:
        raise ValueError(f"angles must be one of {', '.join(ANGLE_UNITS)}; got {angles!r}.")
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {', '.join(FRAMES)}; got {frame!r}.")
    if not path.exists():
        raise FileNotFoundError(f"flight log {path} does not exist.")
    if is_ulog(path):
        from ._ulog import read_ulog

        return read_ulog(path)[0]
    if path.suffix.lower() == ".npz":
        with np.load(path) as z:
            present = list(z.files)
            names = _rename(path, present, columns)
            cols = {
                n: np.asarray(z[k], dtype=float).reshape(-1)
                for n, k in zip(names, present, strict=True)
                if n in REQUIRED_COLUMNS + OPTIONAL_COLUMNS
            }
    else:
        cols, present = _read_csv(path, columns)
    # beta may be absent when motor data is logged instead (a partial beta is a misnaming).
    motor = any(c in cols for c in MOTOR_COLUMNS) and not any(c in cols for c in BETA_COLS)
    quaternion = "qw" in cols
    unlogged = _unlogged_states(path, cols, quaternion) if rates_only else ()
    for name in REQUIRED_COLUMNS:
        if name in ("x4", "x5", "x6") and quaternion or name in unlogged:
            continue
        if name not in cols and not (motor and name in BETA_COLS):
            imu = (
                " A log without position or velocity (attitude and body rates): read it "
                "with rates_only=True (sindyjax fit --rates-only) to fit the rate equations."
                if motor and name in POSITION_COLS + VELOCITY_COLS and "x10" in cols
                else ""
            )
            raise ValueError(
                f"{path}: required column {name!r} is missing{_suggest(name, present)}. "
                "Required: t, x1..x12 and the inputs: beta1..beta4 (body force and torques) "
                "or motor data: u1..u4 (rotor speeds, rad/s), cmd1..cmd4 (normalised "
                "commands) or pwm1..pwm4 (PWM, us)." + imu
            )
    if "cmd1" in cols and "pwm1" in cols:
        raise ValueError(f"{path}: give cmd1..cmd4 or pwm1..pwm4, not both.")
    m = cols["t"].shape[0]
    for group in (U_COLS, CMD_COLS, PWM_COLS, DX_COLS, QUAT_COLS):
        have = [c for c in group if c in cols]
        if have and len(have) != len(group):
            lacking = [c for c in group if c not in cols]
            raise ValueError(f"{path}: optional columns {lacking} are missing while {have} exist.")
    for name, vals in cols.items():
        if name not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            continue
        if vals.shape[0] != m:
            raise ValueError(f"{path}: column {name!r} has {vals.shape[0]} rows, t has {m}.")
        bad = np.flatnonzero(~np.isfinite(vals))
        if bad.size:
            raise ValueError(
                f"{path}: column {name!r}, data row {bad[0] + 1}: value "
                f"{float(vals[bad[0]])} is not finite; remove or repair that sample."
            )
    t = cols["t"]
    if m < 2:
        raise ValueError(f"{path}: a flight needs at least 2 samples; got {m}.")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = bad[0]
        raise ValueError(
            f"{path}: column 't' is not strictly increasing at data row {i + 2} "
            f"(t = {float(t[i + 1])!r} after {float(t[i])!r}); sort the samples and drop "
            "repeated times."
        )
    t = t * TIME_UNITS[time_unit]
    for name in ANGLE_COLS:
        if name in cols:
            cols[name] = cols[name] * ANGLE_UNITS[angles]
    _attitude_and_axes(path, cols, frame)
    for name in unlogged:
        if name not in cols:
            cols[name] = np.zeros(m)
    _check_conventions(path, cols, angles)
    x = np.column_stack([cols[c] for c in STATE_COLS])
    beta = np.column_stack([cols[c] for c in BETA_COLS]) if "beta1" in cols else None
    u = np.column_stack([cols[c] for c in U_COLS]) if U_COLS[0] in cols else None
    dx = np.column_stack([cols[c] for c in DX_COLS]) if DX_COLS[0] in cols else None
    command, unit = None, None
    for group, name in ((CMD_COLS, "normalised"), (PWM_COLS, "pwm")):
        if group[0] in cols:
            command, unit = np.column_stack([cols[c] for c in group]), name
    return Flight(t=t, x=x, beta=beta, u=u, dx=dx, command=command, command_unit=unit)
