"""PX4 ULog files as flights: topics resampled onto one clock, the airborne part selected.

Read through ``pyulog`` (the optional extra ``pip install "sindyjax[px4]"``). Topics used:

* ``vehicle_local_position``: NED position ``x, y, z`` and velocity ``vx, vy, vz``; its
  samples are the flight's clock (the slowest state topic in PX4's default logging);
* ``vehicle_attitude``: the quaternion ``q`` (Hamilton, body FRD to NED), linearly
  interpolated and renormalised, then converted to the schema's ZYX Euler angles;
* ``vehicle_angular_velocity``: body rates ``xyz`` (FRD, rad/s), linearly interpolated;
* motors, held from each sample to the next (the last value at or before each clock tick):
  ``actuator_motors`` (normalised 0..1) before ``actuator_outputs`` (PWM, us); and
  ``esc_status`` rotor speeds (RPM -> rad/s) when the ESCs report them;
* ``vehicle_land_detected`` (``landed``) and ``vehicle_status`` (``arming_state``): the longest
  stretch armed and in the air is kept.

Also returned (:func:`read_ulog`): what was used, PX4's own ``hover_thrust_estimate`` over the
stretch and the thrust-model parameter ``THR_MDL_FAC``, for comparison with an identified map.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._flight import Flight

__all__ = ["read_ulog", "quaternion_to_euler"]

_MOTORS = 4
_ARMED = 2  # vehicle_status.arming_state
_GROUND_MARGIN = 0.1  # m above the ground level at take-off and landing


def quaternion_to_euler(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``(psi, theta, phi)`` (yaw, pitch, roll) of unit quaternions
    ``(w, x, y, z)`` rotating the body frame into the world frame, shape ``(m, 4) -> (m, 3)``."""
    w, x, y, z = np.asarray(q, dtype=float).T
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return np.column_stack([psi, theta, phi])


def _import_pyulog():
    try:
        from pyulog import ULog
    except ImportError:
        raise ValueError(
            'reading PX4 ULog files needs pyulog: pip install "sindyjax[px4]" (or pip '
            "install pyulog)."
        ) from None
    return ULog


def _topic(ulog, name: str):
    found = [d for d in ulog.data_list if d.name == name]
    if not found:
        return None
    return min(found, key=lambda d: d.multi_id)


def _seconds(data, start) -> np.ndarray:
    return (np.asarray(data["timestamp"], dtype=np.int64) - start) * 1e-6


def _hold(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The last value at or before each ``t`` (the first one before the first sample)."""
    idx = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 1)
    return values[idx]


def _interp(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, t_src, values[:, j]) for j in range(values.shape[1])])


def _airborne(ulog, start, t_grid: np.ndarray) -> tuple[np.ndarray, str]:
    """Mask of the grid's samples that are armed and not landed, and how it was decided."""
    keep = np.ones(t_grid.shape, bool)
    how = []
    land = _topic(ulog, "vehicle_land_detected")
    if land is not None:
        landed = _hold(_seconds(land.data, start), np.asarray(land.data["landed"]), t_grid)
        keep &= landed == 0
        how.append("vehicle_land_detected.landed == 0")
    status = _topic(ulog, "vehicle_status")
    if status is not None and "arming_state" in status.data:
        arming = _hold(_seconds(status.data, start), np.asarray(status.data["arming_state"]),
                       t_grid)  # fmt: skip
        keep &= arming == _ARMED
        how.append("vehicle_status armed")
    return keep, " and ".join(how) or "the whole log (no land detector or status topic)"


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    best, start, begin = (0, 0), None, 0
    for i, v in enumerate(np.append(mask, False)):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    del begin
    return best


def read_ulog(path: str | os.PathLike, motors: str = "auto") -> tuple[Flight, dict]:
    """A PX4 ULog as a motor-level :class:`Flight` (no ``beta``) and a description.

    Args:
        path: the ``.ulg`` file.
        motors: which motor topic becomes the flight's commands: ``"auto"`` (``actuator_motors``
            when logged, else ``actuator_outputs``), ``"actuator_motors"`` or
            ``"actuator_outputs"``.

    Returns:
        ``(flight, info)``: the airborne stretch on the clock of ``vehicle_local_position``;
        ``info`` has ``"topics"`` (what was used), ``"airborne"`` (how it was selected,
        ``"start"``/``"end"`` in s from the log's start), ``"rate_hz"``, ``"duration_s"``,
        ``"hover_thrust_estimate"`` (PX4's mean estimate over the stretch, or ``None``) and
        ``"params"`` (``THR_MDL_FAC``, ``MPC_THR_HOVER``, PWM limits when set).

    Raises:
        ValueError: without pyulog (naming the extra), for a log lacking a needed topic (named),
            or when the vehicle was never airborne.
    """
    ULog = _import_pyulog()
    path = Path(path)
    try:
        ulog = ULog(str(path))
    except Exception as exc:  # pyulog raises bare exceptions for damaged files
        raise ValueError(f"{path}: pyulog cannot read this ULog file ({exc}).") from None
    start = ulog.start_timestamp
    need = {
        "vehicle_local_position": ("x", "y", "z", "vx", "vy", "vz"),
        "vehicle_attitude": ("q[0]", "q[1]", "q[2]", "q[3]"),
        "vehicle_angular_velocity": ("xyz[0]", "xyz[1]", "xyz[2]"),
    }
    topics = {}
    for name, fields in need.items():
        d = _topic(ulog, name)
        if d is None or any(f not in d.data for f in fields):
            have = sorted({d.name for d in ulog.data_list})
            raise ValueError(
                f"{path}: the ULog has no {name} topic with {', '.join(fields)}, which a flight "
                f"needs (topics logged: {', '.join(have)})."
            )
        topics[name] = d
    if motors == "auto":
        motors = "actuator_motors" if _topic(ulog, "actuator_motors") else "actuator_outputs"
    if motors not in ("actuator_motors", "actuator_outputs"):
        raise ValueError(f"motors must be 'auto', 'actuator_motors' or 'actuator_outputs'; got "
                         f"{motors!r}.")  # fmt: skip
    mot = _topic(ulog, motors)
    field = "control[{}]" if motors == "actuator_motors" else "output[{}]"
    if mot is None or any(field.format(i) not in mot.data for i in range(_MOTORS)):
        raise ValueError(
            f"{path}: the ULog has no {motors} topic with four motors: a motor-level fit needs "
            "the commands sent to the motors (actuator_motors or actuator_outputs)."
        )
    pos = topics["vehicle_local_position"].data
    t_all = _seconds(pos, start)
    keep, how = _airborne(ulog, start, t_all)
    # Motor commands must be finite (actuator_motors logs NaN for a stopped motor).
    cmd_src = np.column_stack([np.asarray(mot.data[field.format(i)], float) for i in range(4)])
    t_mot = _seconds(mot.data, start)
    cmd_all = _hold(t_mot, cmd_src, t_all)
    keep &= np.all(np.isfinite(cmd_all), axis=1) & (t_all >= t_mot[0])
    i0, i1 = _longest_run(keep)
    if i1 - i0 < 2:
        raise ValueError(f"{path}: the vehicle is never armed and airborne in this log ({how}).")
    # The land detector flips before lift-off and after touch-down; the ground still pushes
    # while the motors spool up or down. Keep the part clear of both ends' ground level.
    z = np.asarray(pos["z"], float)
    above0 = np.flatnonzero(z[i0:i1] < z[i0] - _GROUND_MARGIN)
    above1 = np.flatnonzero(z[i0:i1] < z[i1 - 1] - _GROUND_MARGIN)
    if above0.size and above1.size and above1[-1] > above0[0]:
        i0, i1 = i0 + above0[0], i0 + above1[-1] + 1
        how += f", more than {_GROUND_MARGIN} m above the take-off and landing heights"
    t = t_all[i0:i1]
    x = np.zeros((t.shape[0], 12))
    x[:, 0:3] = np.column_stack([np.asarray(pos[k], float)[i0:i1] for k in ("x", "y", "z")])
    x[:, 6:9] = np.column_stack([np.asarray(pos[k], float)[i0:i1] for k in ("vx", "vy", "vz")])
    att = topics["vehicle_attitude"].data
    q = np.column_stack([np.asarray(att[f"q[{i}]"], float) for i in range(4)])
    t_att = _seconds(att, start)
    # Interpolate the quaternion along its sign-continuous path, then renormalise.
    flip = np.cumprod(np.r_[1.0, np.sign(np.sum(q[1:] * q[:-1], axis=1) + 1e-300)])
    qi = _interp(t_att, q * flip[:, None], t)
    qi /= np.linalg.norm(qi, axis=1, keepdims=True)
    x[:, 3:6] = quaternion_to_euler(qi)
    rates = topics["vehicle_angular_velocity"].data
    w = np.column_stack([np.asarray(rates[f"xyz[{i}]"], float) for i in range(3)])
    x[:, 9:12] = _interp(_seconds(rates, start), w, t)
    command = cmd_all[i0:i1]
    unit = "normalised" if motors == "actuator_motors" else "pwm"
    used = {
        "position, velocity (NED)": "vehicle_local_position",
        "attitude": "vehicle_attitude.q -> ZYX Euler",
        "body rates": "vehicle_angular_velocity.xyz",
        "motors": f"{motors} ({'0..1' if unit == 'normalised' else 'PWM us'}, held)",
    }
    u = None
    esc = _topic(ulog, "esc_status")
    rpm_fields = [f"esc[{i}].esc_rpm" for i in range(_MOTORS)]
    if esc is not None and all(f in esc.data for f in rpm_fields):
        rpm = np.column_stack([np.asarray(esc.data[f], float) for f in rpm_fields])
        held = _hold(_seconds(esc.data, start), rpm, t)
        if np.all(np.median(np.abs(held), axis=0) > 100):  # ESCs that report a speed
            u = np.abs(held) * 2 * np.pi / 60.0
            used["rotor speeds"] = "esc_status.esc_rpm (rad/s, held)"
    hover = _topic(ulog, "hover_thrust_estimate")
    estimate = None
    if hover is not None and "hover_thrust" in hover.data:
        th = _seconds(hover.data, start)
        sel = (th >= t[0]) & (th <= t[-1])
        if "valid" in hover.data:
            sel &= np.asarray(hover.data["valid"]) > 0
        if sel.any():
            estimate = float(np.mean(np.asarray(hover.data["hover_thrust"], float)[sel]))
    params = {
        k: float(ulog.initial_parameters[k])
        for k in ("THR_MDL_FAC", "MPC_THR_HOVER", "PWM_MAIN_MIN", "PWM_MAIN_MAX")
        if k in ulog.initial_parameters
    }
    info = {
        "topics": used,
        "airborne": how,
        "start": float(t[0]),
        "end": float(t[-1]),
        "duration_s": float(t[-1] - t[0]),
        "log_duration_s": float((ulog.last_timestamp - start) * 1e-6),
        "rate_hz": float((t.shape[0] - 1) / (t[-1] - t[0])),
        "samples": int(t.shape[0]),
        "hover_thrust_estimate": estimate,
        "params": params,
    }
    flight = Flight(t - t[0], x, None, u=u, command=command, command_unit=unit)
    return flight, info
