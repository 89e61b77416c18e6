"""What the command implementations share: reading logs with sampling checks, progress, JSON.

Sampling checks (:func:`load_logs`), from the log's ``t`` column:

* a median step of 0.5 s or more (or under 10 us) is refused: such a log is almost surely in
  milliseconds (or microseconds) read as seconds, which silently rescales every coefficient;
  the message gives the step and the ``--time-unit`` to pass;
* uneven steps (jitter or gaps) are handled by every left-hand side that uses each interval's
  own length (the integral and weak forms, finite differences, Savitzky-Golay): a warning
  gives the numbers and says when ``--uniform-time`` is the right reading; the spectral method
  needs a uniform grid and is refused with the numbers.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading

import jax
import numpy as np
from tqdm.auto import tqdm

from .._status import Status
from ..data import Flight, load_flight, read_ulog
from ..data._logs import is_ulog, sampling
from ._io import CliError, write_text

__all__ = [
    "Progress",
    "first_failed",
    "load_logs",
    "report_status",
    "require_finite",
    "warn",
    "write_json",
]

#: spread of the steps (relative std) above which a log counts as unevenly sampled.
JITTER = 1e-3
#: largest step over the median above which a log has gaps (a dropped sample gives 2).
GAP_RATIO = 1.75


def warn(message: str) -> None:
    """One warning line on stderr (printed even with ``--quiet``)."""
    print(f"warning: {message}", file=sys.stderr)


def _check_units(path: str, flight: Flight, unit: str) -> None:
    s = sampling(flight.t)
    if s.median_dt >= 0.5 or s.median_dt < 1e-5:
        raw = s.median_dt / {"s": 1.0, "ms": 1e-3, "us": 1e-6}[unit]
        guess = "ms" if 0.5 <= s.median_dt < 500 else ("us" if s.median_dt >= 500 else "s")
        seconds = "" if unit == "s" else f" ({s.median_dt:.6g} s)"
        raise CliError(
            f"{path}: the median step of t is {raw:.6g} {unit}{seconds}, implausible for a "
            f"quadcopter log; if t is in {guess}, pass --time-unit {guess}."
        )


def _uniform(flight: Flight) -> Flight:
    """``t`` replaced by the least-squares line through (sample index, stamp): the rate of a
    fixed-rate log to ``std(jitter) / m^1.5``, not to ``std(jitter) / m`` as its end points."""
    t = np.asarray(flight.t, dtype=float)
    k = np.arange(t.shape[0], dtype=float)
    slope, intercept = np.polyfit(k, t, 1)
    t = intercept + slope * k
    return Flight(t, flight.x, flight.beta, flight.u, flight.dx, flight.command,
                  flight.command_unit)  # fmt: skip


def _check_sampling(path: str, flight: Flight, method: str) -> None:
    s = sampling(flight.t)
    gaps = s.largest / s.median_dt > GAP_RATIO
    if s.spread <= JITTER and not gaps:
        return
    if method == "spectral":
        raise CliError(
            f"{path}: t is not uniformly sampled ({s.describe()}); the spectral derivative "
            "needs a uniform grid: use --derivative integral (the default), or --uniform-time "
            "if the log was sampled at a fixed rate."
        )
    if gaps:
        warn(
            f"{path}: uneven sampling ({s.describe()}, largest step at t = {s.largest_at:.4g} "
            "s); each interval's own length is used and the input is assumed held over it, "
            "which is wrong if samples were dropped while the input changed."
        )
    else:
        warn(
            f"{path}: the time steps jitter ({s.describe()}); each interval's own length is "
            "used, right if t holds the true sample times; if the log was sampled at a fixed "
            "rate and only the stamps jitter, pass --uniform-time."
        )


def motor_level(flights: list[Flight]) -> bool:
    """Whether the logs carry motor data instead of beta (all or none; else a CliError)."""
    kinds = {f.beta is None for f in flights}
    if len(kinds) > 1:
        raise CliError(
            "some logs have beta1..beta4 and some only motor data: fit them separately, or "
            "give every log the same inputs."
        )
    return kinds.pop()


def _motor_lag(flights: list[Flight], args):
    """``--motor-lag`` for :func:`sindyjax.fit_motors`: the default is ``"auto"`` for
    ``discover`` on command or PWM logs (finding what the model lacks is its job) and for
    ``design`` (the same map as the report it reads), else none."""
    lag = getattr(args, "motor_lag", None)
    if lag is None:
        commands = all(f.command is not None for f in flights)
        speed = getattr(args, "inputs", None) == "speed"
        profiled = getattr(args, "command", "") in ("discover", "design")
        lag = "auto" if profiled and commands and not speed else "none"
    return None if lag == "none" else lag


def motor_fit(flights: list[Flight], args):
    """:func:`sindyjax.fit_motors` with the command line's motor options."""
    from ..quadcopter import fit_motors

    return fit_motors(
        flights,
        args.inputs,
        airframe=args.airframe,
        arm=args.arm,
        mass=args.mass,
        pwm_range=tuple(args.pwm_range),
        threshold=getattr(args, "threshold", 1e-3),
        rates_only=getattr(args, "rates_only", False),
        motor_lag=_motor_lag(flights, args),
        rotor_reaction={"auto": "auto", "on": True, "off": False, None: None}[
            getattr(args, "rotor_reaction", None)
        ],
    )


def _print_ulog(path: str, info: dict, args) -> None:
    """What was read from a ULog file (one block on stdout, unless ``--quiet``)."""
    if getattr(args, "quiet", False):
        return
    print(
        f"{path}: PX4 ULog, {info['samples']} samples at {info['rate_hz']:.4g} Hz, "
        f"{info['duration_s']:.4g} s of {info['log_duration_s']:.4g} s (t = {info['start']:.4g}"
        f"..{info['end']:.4g} s: {info['airborne']})"
    )
    for what, topic in info["topics"].items():
        print(f"  {what}: {topic}")
    if info["rate_hz"] < 50:
        warn(
            f"{path}: logged at {info['rate_hz']:.3g} Hz: the motor commands are snapshots of "
            "a faster signal, so the rate equations (10-12) are barely identifiable; the "
            "thrust balance (eq 9) still is. Log at 100 Hz or more (PX4: SDLOG_PROFILE "
            "high rate) to identify the mixer."
        )


def column_map(spec: str | None) -> dict[str, str] | None:
    """``--columns``: ``KEY=NAME`` pairs (commas or lines) or a JSON object, inline or a file."""
    if not spec:
        return None
    text = spec
    if os.path.isfile(spec):
        with open(spec) as fh:
            text = fh.read()
    text = text.strip()
    if text.startswith("{"):
        try:
            mapping = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CliError(f"--columns: not valid JSON ({exc}).") from None
        return {str(k): str(v) for k, v in mapping.items()}
    mapping = {}
    for item in text.replace("\n", ",").split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise CliError(f"--columns: {item!r} is not KEY=NAME (e.g. x1=pos_x).")
        key, name = (p.strip() for p in item.split("=", 1))
        mapping[key] = name
    return mapping


def load_logs(paths: list[str], args, method: str = "auto") -> list[Flight]:
    """Read logs with ``args.time_unit`` / ``args.uniform_time`` and check their sampling."""
    flights = []
    columns = column_map(getattr(args, "columns", None))
    for path in paths:
        if is_ulog(path):
            flight, info = read_ulog(path)
            _print_ulog(path, info, args)
            flights.append(_on_device(flight))
            continue
        flight = load_flight(
            path,
            time_unit=args.time_unit,
            angles=args.angles,
            columns=columns,
            frame=getattr(args, "frame", "ned"),
            rates_only=getattr(args, "rates_only", False),
        )
        _check_units(path, flight, args.time_unit)
        if args.uniform_time:
            flight = _uniform(flight)
        else:
            _check_sampling(path, flight, method)
        flights.append(_on_device(flight))
    return flights


def _on_device(flight: Flight) -> Flight:
    """The log's arrays moved to the device once with ``jax.device_put``: ``jnp.asarray`` of a
    NumPy array runs a small "stage" program, traced, lowered and looked up in the cache on
    every run (three per log in ``sindyjax fit``). Only in float64 mode (the default): under
    ``--float32`` the arrays stay NumPy, so code that widens them to float64 still can."""
    if not jax.config.jax_enable_x64:
        return flight
    arrays = (flight.t, flight.x, flight.beta, flight.u, flight.dx, flight.command)
    moved = (None if a is None else jax.device_put(a) for a in arrays)
    return Flight(*moved, command_unit=flight.command_unit)


def require_finite(what: str, *arrays) -> None:
    """Refuse NaN or inf in a result (with the persistent cache on, a failed in-program check
    gives NaN instead of its message; see :func:`sindyjax.cli._main._configure_jax`)."""
    if all(np.all(np.isfinite(np.asarray(a))) for a in arrays):
        return
    raise CliError(
        f"{what} came out NaN or infinite: a check inside the computation failed (e.g. "
        "linearly dependent candidates or a diverging solve); rerun with --no-cache to see "
        "that check's own message."
    )


def first_failed(*names: str) -> str:
    """The first of the stages' :class:`~sindyjax.Status` names that is not ``"successful"``
    (stages in the order they ran), else ``"successful"``: a command's overall ``"status"``."""
    return next((n for n in names if n != "successful"), "successful")


def report_status(name: str) -> None:
    """On failure, the :class:`~sindyjax.Status` message of ``name`` as a warning line."""
    if name != "successful":
        warn(f"status {name}: {Status[getattr(Status, name)]}")


def _json_safe(obj):
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: str, obj: dict) -> None:
    """Strict JSON (NaN/inf -> null), written atomically."""
    write_text(path, json.dumps(_json_safe(obj), indent=1, allow_nan=False) + "\n")


class Progress:
    """A stage bar on stderr: ``with Progress(["load", "fit"], quiet) as p: p.next("fit")``.

    The jitted computations are not incremental, so the bar counts named stages and shows the
    one under way (and tqdm's elapsed time); hidden with ``--quiet`` or when stderr is not a
    terminal (tqdm's own rule, ``disable=None``).
    """

    def __init__(self, stages: list[str], quiet: bool, desc: str):
        self._bar = tqdm(
            total=len(stages),
            desc=desc,
            file=sys.stderr,
            disable=True if quiet else None,
            bar_format="{desc}: {n_fmt}/{total_fmt} [{elapsed}] {postfix}",
            leave=False,
        )
        self._started = False
        self._stop = threading.Event()
        # The stages are long single calls: refresh the elapsed time twice a second meanwhile.
        self._ticker = threading.Thread(target=self._tick, daemon=True)
        if not self._bar.disable:
            self._ticker.start()

    def _tick(self) -> None:
        while not self._stop.wait(0.5):
            self._bar.refresh()

    def next(self, stage: str) -> None:
        """Mark the previous stage done and show ``stage``."""
        if self._started:
            self._bar.update(1)
        self._started = True
        self._bar.set_postfix_str(stage)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._ticker.is_alive():
            self._ticker.join()
        if self._started and exc[0] is None:
            self._bar.update(1)
        self._bar.close()
