"""The argument parsers of every ``sindyjax`` command, built from the standard library only.

Nothing here imports NumPy, JAX or the rest of sindyjax, so ``sindyjax --help`` and argument
errors answer in a few tens of milliseconds; ``sindyjax.cli._main`` imports a command's
implementation (``sindyjax.cli._<command>``) only after its arguments parsed and validated.
The vocabularies checked here (effect names and ranges, ``--option`` keys) are tested against
the functions they feed (``tests/test_cli_errors.py``), so they cannot drift.
"""

from __future__ import annotations

import argparse
import math

__all__ = [
    "COMMANDS",
    "check_arguments",
    "EFFECTS",
    "OPTION_KEYS",
    "OUTPUTS",
    "build_parser",
    "parse_effects",
    "parse_options",
]

#: command -> one-line description (also the order of ``sindyjax --help``).
COMMANDS = {
    "reproduce": "the paper's experiment: simulate, fit classical and masked SINDy, report",
    "simulate": "write a simulated flight log (CSV/NPZ)",
    "fit": "fit the paper's structure to flight logs",
    "control": "identify, trim, linearise, design an LQR and fly the identified vehicle",
    "discover": "find, name and add effects missing from the model",
    "design": "plan the next flight that answers what a discover report left open",
}

#: command -> (attribute, kind) of every path it writes; validated before any work.
OUTPUTS = {
    "reproduce": (("out", "dir"), ("json", "file")),
    "simulate": (("out", "file"),),
    "fit": (("json", "file"),),
    "control": (("json", "file"),),
    "discover": (("json", "file"),),
    "design": (("out", "file"), ("figure", "file"), ("json", "file")),
}

#: command -> attributes holding input logs (a path or a list of paths).
INPUTS = {
    "fit": ("data", "validate"),
    "control": ("data",),
    "discover": ("data", "validate"),
    "design": ("data",),
}

#: effect -> (values, unit, lower, upper): a copy of :data:`sindyjax.quadcopter.EFFECT_NAMES`
#: (shape, unit, valid range) that needs no JAX import; tests/test_cli_errors.py keeps the two
#: identical.
EFFECTS = {
    "linear_drag": (3, "1/s", 0.0, 5.0),
    "quadratic_drag": (3, "1/m", 0.0, 5.0),
    "rotor_drag": (1, "kg/rad", 0.0, 1e-3),
    "rate_damping": (3, "1/s", 0.0, 50.0),
    "rotor_gyroscopic": (1, "kg m^2", 0.0, 1e-5),
    "ground_effect": (1, "1 (gain)", 0.0, 1.5),
    "motor_lag": (1, "s", 0.0, 0.5),
    "euler_kinematics": (1, "1 (blend)", 0.0, 1.0),
    "torque_bias": (3, "N m", -math.inf, math.inf),
    "constant_force": (3, "N", -math.inf, math.inf),
    "wind": (3, "m/s", -15.0, 15.0),
}
#: deprecated effect name -> its name (:data:`sindyjax.quadcopter.EFFECT_ALIASES`).
EFFECT_ALIASES = {"rotor_inertia": "rotor_gyroscopic"}

#: derivative method of ``sindyjax fit`` -> its ``--option`` keys and their types.
OPTION_KEYS = {
    "auto": {},
    "given": {},
    "integral": {
        "form": str,
        "window": int,
        "span": int,
        "stride": int,
        "rule": str,
        "nodes": int,
    },
    "weak": {"width": int, "stride": int, "degree": int, "rule": str, "nodes": int},
    "finite_difference": {"order": int, "periodic": bool},
    "savitzky_golay": {"window_length": int, "polyorder": int},
    "spectral": {"cutoff": float, "detrend": bool},
    "smoothed_finite_difference": {
        "order": int,
        "smoother_window": int,
        "smoother_polyorder": int,
    },
}
DERIVATIVE_METHODS = tuple(OPTION_KEYS)


class ArgumentError(ValueError):
    """A bad argument value: one line, exit code 2."""


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Appends ``(default: X)`` to every option that has a meaningful default."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or default is None
            or default is argparse.SUPPRESS
            or isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
            or default == []
        ):
            return text
        return text + " (default: %(default)s)"


def _number(value: str, name: str) -> float:
    try:
        out = float(value)
    except ValueError:
        raise ArgumentError(f"{name}: {value!r} is not a number.") from None
    return out


def parse_effects(items: list[str]) -> dict:
    """``NAME=V`` / ``NAME=V1,V2,V3`` items -> :class:`~sindyjax.quadcopter.Effects` keywords.

    A single value of a 3-vector effect is used on all three axes. Raises ``ValueError`` for an
    unknown name, a wrong count, or a value that is NaN, infinite or outside the valid range.
    """
    out = {}
    for item in items:
        if "=" not in item:
            raise ArgumentError(f"--effect expects NAME=VALUE (e.g. motor_lag=0.03); got {item!r}.")
        name, value = (s.strip() for s in item.split("=", 1))
        name = EFFECT_ALIASES.get(name, name)
        if name not in EFFECTS:
            raise ArgumentError(f"unknown effect {name!r}; known effects: {', '.join(EFFECTS)}.")
        size, unit, lo, hi = EFFECTS[name]
        vals = [_number(v, f"--effect {name}") for v in value.split(",")]
        if len(vals) not in ((1, 3) if size == 3 else (1,)):
            want = "1 or 3 values" if size == 3 else "one value"
            raise ArgumentError(f"--effect {name} takes {want}; got {len(vals)}.")
        for v in vals:
            if not (math.isfinite(v) and lo <= v <= hi):
                rng = f"in [{lo:g}, {hi:g}]" if math.isfinite(hi) else "any finite number"
                raise ArgumentError(f"--effect {name}={value}: each value must be {rng} ({unit}).")
        out[name] = vals * 3 if size == 3 and len(vals) == 1 else (vals if size == 3 else vals[0])
    return out


def _convert(key: str, text: str, kind: type):
    if kind is bool:
        if text.lower() not in ("true", "false"):
            raise ArgumentError(f"--option {key} takes true or false; got {text!r}.")
        return text.lower() == "true"
    if kind is int:
        try:
            return int(text)
        except ValueError:
            raise ArgumentError(f"--option {key} takes an integer; got {text!r}.") from None
    if kind is float:
        return _number(text, f"--option {key}")
    return text


def parse_options(method: str, items: list[str]) -> dict:
    """``KEY=VALUE`` items -> keyword options of ``method``, each key checked and typed."""
    keys = OPTION_KEYS[method]
    out = {}
    for item in items:
        if "=" not in item:
            raise ArgumentError(f"--option expects KEY=VALUE (e.g. order=4); got {item!r}.")
        key, value = (s.strip() for s in item.split("=", 1))
        if key not in keys:
            valid = ", ".join(keys) if keys else "none"
            hint = " (choose --derivative explicitly)" if method == "auto" else ""
            raise ArgumentError(
                f"--option {key!r} is not an option of --derivative {method}{hint}; "
                f"its keys: {valid}."
            )
        out[key] = _convert(key, value, keys[key])
    return out


def _option_help() -> str:
    parts = [f"{m}: {', '.join(k)}" for m, k in OPTION_KEYS.items() if k]
    return "an option of the chosen --derivative method, repeatable; keys per method: " + (
        "; ".join(parts)
    )


def _common(p: argparse.ArgumentParser, log_input: bool = True) -> None:
    p.add_argument("--quiet", action="store_true", help="print nothing but errors (no progress)")
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="do not use the persistent compilation cache (also: SINDYJAX_NO_CACHE=1; the cache "
        "lives in $SINDYJAX_CACHE_DIR, else $XDG_CACHE_HOME/sindyjax/jax, else "
        "~/.cache/sindyjax/jax)",
    )
    if log_input:
        p.add_argument(
            "--time-unit",
            choices=("s", "ms", "us"),
            default="s",
            help="unit of the logs' t column (times are converted to seconds)",
        )
        p.add_argument(
            "--angles",
            choices=("rad", "deg"),
            default="rad",
            help="unit of the logs' angles x4..x6 and body rates x10..x12 (and their dx "
            "columns); converted to radians",
        )
        p.add_argument(
            "--frame",
            choices=("ned", "enu"),
            default="ned",
            help="axes of the logs: ned (the schema: NED world, FRD body) or enu (ROS and "
            "motion-capture exports: ENU world, FLU body), converted to NED/FRD",
        )
        p.add_argument(
            "--columns",
            metavar="MAP",
            help="the logs' column names for schema columns: KEY=NAME pairs separated by "
            "commas (x1=pos_x,qw=quat_w,cmd1=motor0,...), or a file of such pairs (one a "
            "line, or JSON)",
        )
        p.add_argument(
            "--uniform-time",
            action="store_true",
            help="replace t by the least-squares uniform grid through its stamps (for a log "
            "sampled at a fixed rate whose time stamps jitter)",
        )
        _motor_options(p)


def _motor_lag(text: str):
    """``--motor-lag``: ``auto``, ``none`` or a time constant in s."""
    if text in ("auto", "none"):
        return text
    try:
        tau = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected auto, none or a time constant in s; got {text!r}"
        ) from None
    if not 0.0 <= tau <= 0.5:
        raise argparse.ArgumentTypeError(f"a time constant in [0, 0.5] s; got {text}")
    return tau


def _motor_options(p: argparse.ArgumentParser) -> None:
    """Options of a motor-level log (no beta columns: rotor speeds, commands or PWM)."""
    g = p.add_argument_group(
        "motor-level logs (no beta columns: the thrust map and mixer are identified)"
    )
    g.add_argument(
        "--inputs",
        choices=("speed", "command", "pwm"),
        help="which motor data to model: rotor speeds u1..u4 (rad/s), normalised commands "
        "cmd1..cmd4 or PWM pwm1..pwm4 (default: what the log has, commands before speeds)",
    )
    g.add_argument(
        "--airframe",
        choices=("quad_x", "quad_plus", "paper"),
        help="take the mixer from this airframe (PX4 motor numbering; 'paper': eqs 18-21) "
        "instead of identifying it",
    )
    g.add_argument("--arm", type=float, help="arm length in m (with --airframe)")
    g.add_argument(
        "--mass", type=float, help="the vehicle's mass in kg: the thrust coefficient is read too"
    )
    g.add_argument(
        "--motor-lag",
        type=_motor_lag,
        default=None,
        metavar="auto|none|TAU",
        help="a first-order lag between the commands and the thrust: 'auto' profiles its time "
        "constant (kept when the data show it), 'none', or TAU in s (default: auto for "
        "discover and design on command or PWM logs, none otherwise)",
    )
    g.add_argument(
        "--rotor-reaction",
        choices=("auto", "on", "off"),
        default=None,
        help="the rotors' reaction to their acceleration (rotor inertia) in the yaw equation: "
        "'auto' keeps it when the data show it (default with the motor lag profiled, else off)",
    )
    g.add_argument(
        "--pwm-range",
        type=float,
        nargs=2,
        default=(1000.0, 2000.0),
        metavar=("LOW", "HIGH"),
        help="PWM (us) of zero and full command",
    )


def _add_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="reproduce_out", help="folder for the PNG figures")
    p.add_argument("--json", default=None, help="write the results as JSON to this file")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the headline flight")
    p.add_argument(
        "--noise",
        type=float,
        default=0.01,
        help="derivative noise relative to each channel's std (0.01 = 1%%)",
    )
    p.add_argument(
        "--state-noise",
        type=float,
        default=0.0,
        help="state noise relative to each channel's std (0.01 = 1%%)",
    )
    p.add_argument("--threshold", type=float, default=1e-3, help="STLSQ threshold lambda")
    p.add_argument("--flights", type=int, default=20, help="simulated flights for the statistics")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    _common(p, log_input=False)


def _add_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output log (.csv or .npz)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of excitation and noise")
    p.add_argument(
        "--vehicle",
        choices=("rolling_spider", "mambo"),
        default="rolling_spider",
        help="vehicle preset: Parrot Rolling Spider (0.068 kg) or Mambo (0.063 kg)",
    )
    p.add_argument("--samples", type=int, default=2001, help="number of samples, 5 ms apart")
    p.add_argument(
        "--excitation",
        choices=("multisine", "prbs", "chirp", "none"),
        default="multisine",
        help="input excitation added to the hover controller on beta1..beta4",
    )
    p.add_argument("--prbs-hold", type=int, default=4, help="samples per PRBS level")
    p.add_argument(
        "--noise",
        "--state-noise",
        dest="state_noise",
        type=float,
        default=0.0,
        help="state noise relative to each channel's std (0.01 = 1%%)",
    )
    p.add_argument(
        "--derivative-noise",
        type=float,
        default=0.0,
        help="derivative (dx) noise relative to each channel's std",
    )
    p.add_argument("--no-derivatives", action="store_true", help="omit the dx1..dx12 columns")
    p.add_argument("--no-rotor-speeds", action="store_true", help="omit the u1..u4 columns")
    effects = "; ".join(
        f"{n} ({'1 or 3 values' if s == 3 else '1 value'}, {u}, "
        + (f"in [{lo:g}, {hi:g}]" if math.isfinite(hi) else "any")
        + ")"
        for n, (s, u, lo, hi) in EFFECTS.items()
    )
    p.add_argument(
        "--effect",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=f"hide a physical effect in the plant, repeatable (values outside the valid range "
        f"are refused; rotor_inertia is a deprecated name of rotor_gyroscopic); {effects}",
    )
    _common(p, log_input=False)


def _add_fit(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="FLIGHT",
        help="flight log(s) (.csv/.npz, the sindyjax schema); several logs are fitted together "
        "without differencing across their boundaries",
    )
    p.add_argument(
        "--derivative",
        choices=DERIVATIVE_METHODS,
        default="auto",
        help="left-hand side: 'auto' uses the logged dx1..dx12 when every log has them, else "
        "the held-input integral form; 'weak' is weak SINDy; the others are pointwise "
        "derivative estimates",
    )
    p.add_argument(
        "--option", action="append", default=[], metavar="KEY=VALUE", help=_option_help()
    )
    p.add_argument("--threshold", type=float, default=1e-3, help="STLSQ threshold lambda")
    p.add_argument(
        "--classical",
        action="store_true",
        help="classical SINDy on all 16x12 candidates (default: the paper's template Xi0)",
    )
    p.add_argument("--max-iter", type=int, default=10, help="STLSQ rounds")
    p.add_argument("--json", metavar="OUT", help="write the result as JSON to this file")
    p.add_argument(
        "--refine",
        action="store_true",
        help="refine the fit by trajectory matching and report the refined model",
    )
    p.add_argument(
        "--validate",
        metavar="OTHER",
        help="held-out flight log for the refinement's validation errors (with --refine)",
    )
    p.add_argument(
        "--rates-only",
        action="store_true",
        help="a motor-level log of attitude and body rates without position or velocity (an "
        "IMU log; t, x10..x12 and the motor columns required): fit the rate equations 10-12 "
        "alone (mixer, curve factor, inertia ratios; no thrust per unit mass)",
    )
    _common(p)


def _add_control(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="FLIGHT",
        help="flight log(s) (.csv/.npz/.ulg); several flights of one vehicle are fitted "
        "together, without differencing across their boundaries",
    )
    p.add_argument(
        "--classical",
        action="store_true",
        help="classical STLSQ over all 16 x 12 coefficients (Listing A1) instead of the masked fit",
    )
    p.add_argument("--threshold", type=float, default=1e-3, help="STLSQ threshold lambda")
    p.add_argument(
        "--derivative",
        choices=DERIVATIVE_METHODS,
        default="auto",
        help="left-hand side of the fit, as in `sindyjax fit` (auto: logged dx, else the "
        "held-input integral form)",
    )
    p.add_argument(
        "--q",
        default="1",
        help="LQR state weight: one number (times I12) or 12 comma-separated diagonal entries",
    )
    p.add_argument(
        "--r",
        default=None,
        help="LQR input weight: one number (times I4) or 4 comma-separated diagonal entries "
        "(default 1e6 for a beta log in N and N m; 1 for a motor-level log, whose inputs are "
        "in units of one motor's thrust and torque)",
    )
    p.add_argument(
        "--free-attitude",
        action="store_true",
        help="solve for pitch and roll at the trim as well (models with constant forces)",
    )
    p.add_argument("--altitude", type=float, default=1.0, help="hover altitude in m")
    p.add_argument("--duration", type=float, default=80.0, help="closed-loop flight in s")
    p.add_argument("--climb-time", type=float, default=0.0, help="smooth climb in s (0 = step)")
    p.add_argument("--json", required=True, help="write the result here (JSON)")
    _common(p)


def _add_discover(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="FLIGHT",
        help="training flight log(s) (.csv/.npz/.ulg); several flights of one vehicle are "
        "used together, rows built flight by flight (at least 4 s in all)",
    )
    p.add_argument(
        "--validate",
        default=None,
        nargs="+",
        metavar="FLIGHT",
        help="held-out flight log(s) (.csv/.npz/.ulg)",
    )
    p.add_argument("--json", default=None, help="write the report to this JSON file")
    p.add_argument(
        "--effects",
        default=None,
        help="comma-separated catalogue names to select from (default: every registered "
        'effect; `python -c "import sindyjax as sj; print([e.name for e in '
        'sj.quadcopter.discovery.catalogue()])"` lists them)',
    )
    p.add_argument(
        "--no-derivatives",
        action="store_true",
        help="ignore logged derivative columns and use the held-input integral form",
    )
    p.add_argument(
        "--alpha", type=float, default=1e-4, help="significance level of each effect's test"
    )
    p.add_argument("--horizon", type=float, default=0.25, help="simulation window of the gap, in s")
    p.add_argument(
        "--rotor-radius", type=float, default=0.033, help="rotor radius in m (ground effect)"
    )
    p.add_argument(
        "--pairs",
        action="store_true",
        help="when no single effect passes, also try pairs that only explain together",
    )
    _common(p)


def _add_design(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="FLIGHT",
        help="the flight(s) the report was made from (as given to discover --data)",
    )
    p.add_argument("--report", required=True, help="the report of `sindyjax discover --json` on it")
    p.add_argument(
        "--out", required=True, help="write the plan here (CSV: t,x_ref,y_ref,z_ref,yaw_ref)"
    )
    p.add_argument(
        "--figure", default=None, help="figure of the planned path (default: OUT with .png)"
    )
    p.add_argument("--json", default=None, help="write the plan and its statistics as JSON")
    p.add_argument("--duration", type=float, default=20.0, help="plan length in s")
    p.add_argument(
        "--box",
        type=float,
        nargs=3,
        default=(2.0, 2.0, 3.0),
        metavar=("X", "Y", "ZMAX"),
        help="stay within |x| <= X, |y| <= Y (m) and below height ZMAX (m)",
    )
    p.add_argument("--waypoints", type=int, default=None, help="waypoints (default: one per 3 s)")
    p.add_argument("--max-speed", type=float, default=1.5, help="speed limit in m/s")
    p.add_argument("--max-tilt", type=float, default=0.35, help="tilt limit in rad")
    p.add_argument(
        "--min-height",
        type=float,
        default=None,
        help="ground clearance in m (default 1.5 rotor radii)",
    )
    p.add_argument(
        "--questions",
        default=None,
        help="comma-separated kinds to answer: ground_effect, separate, mass, inertia "
        "(default: every open one)",
    )
    p.add_argument("--steps", type=int, default=40, help="gradient steps of the design")
    _common(p)


def _nonneg(args, *names: str) -> None:
    for name in names:
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise ArgumentError(
                f"--{name.replace('_', '-')} must be a non-negative number; got {v}."
            )


def _positive(args, *names: str) -> None:
    for name in names:
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ArgumentError(f"--{name.replace('_', '-')} must be positive; got {v}.")


def weights(text: str, n: int, name: str) -> list[float]:
    """``--q``/``--r``: one number (times the identity) or ``n`` diagonal entries."""
    try:
        vals = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ArgumentError(
            f"--{name} must be one number (a multiple of the identity) or {n} comma-separated "
            f"diagonal entries; got {text!r}."
        ) from None
    if len(vals) == 1:
        vals = vals * n
    if len(vals) != n:
        raise ArgumentError(f"--{name} needs 1 or {n} values (diagonal); got {len(vals)}.")
    if not all(math.isfinite(v) for v in vals):
        raise ArgumentError(f"--{name} values must be finite; got {text!r}.")
    return vals


def check_arguments(command: str, args) -> None:
    """Every check of argument values that needs no file and no JAX (raises ValueError)."""
    if command == "fit":
        if args.validate and not args.refine:
            raise ArgumentError("--validate needs --refine (the refinement's held-out flight).")
        if args.refine and len(args.data) != 1:
            raise ArgumentError("--refine refines on one flight; pass a single --data log.")
        _nonneg(args, "threshold")
        if args.max_iter < 1:
            raise ArgumentError(f"--max-iter must be at least 1; got {args.max_iter}.")
        parse_options(args.derivative, args.option)
    elif command == "control":
        _nonneg(args, "threshold", "climb_time")
        _positive(args, "altitude", "duration")
        if args.climb_time >= args.duration:
            raise ArgumentError(
                f"--climb-time ({args.climb_time} s) must be shorter than --duration "
                f"({args.duration} s)."
            )
        weights(args.q, 12, "q")
        if args.r is not None:
            weights(args.r, 4, "r")
    elif command == "simulate":
        if args.samples < 2:
            raise ArgumentError(f"--samples must be at least 2; got {args.samples}.")
        if args.prbs_hold < 1:
            raise ArgumentError(f"--prbs-hold must be at least 1; got {args.prbs_hold}.")
        _nonneg(args, "state_noise", "derivative_noise")
        if args.no_derivatives and args.derivative_noise > 0:
            raise ArgumentError("--derivative-noise has no effect with --no-derivatives.")
        parse_effects(args.effect)
    elif command == "reproduce":
        _nonneg(args, "noise", "state_noise", "threshold")
        if args.flights < 1:
            raise ArgumentError(f"--flights must be at least 1; got {args.flights}.")
    elif command == "design":
        _positive(args, "duration", "max_speed", "max_tilt")
        if not all(math.isfinite(b) and b > 0 for b in args.box):
            raise ArgumentError(f"--box X Y ZMAX must be positive metres; got {args.box}.")
        if args.min_height is not None:
            _positive(args, "min_height")
        if args.waypoints is not None and args.waypoints < 2:
            raise ArgumentError(f"--waypoints must be at least 2; got {args.waypoints}.")
        if args.steps < 0:
            raise ArgumentError(f"--steps must be non-negative; got {args.steps}.")
    elif command == "discover":
        _positive(args, "alpha", "horizon", "rotor_radius")
        if not args.alpha < 1:
            raise ArgumentError(f"--alpha is a significance level in (0, 1); got {args.alpha}.")


_ADDERS = {
    "reproduce": _add_reproduce,
    "simulate": _add_simulate,
    "fit": _add_fit,
    "control": _add_control,
    "discover": _add_discover,
    "design": _add_design,
}


def build_parser(version: str) -> argparse.ArgumentParser:
    """The ``sindyjax`` parser with every subcommand (standard library only)."""
    parser = argparse.ArgumentParser(
        prog="sindyjax",
        description="Differentiable system identification in JAX.",
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"sindyjax {version}")
    parser.add_argument(
        "--float32",
        action="store_true",
        help="compute in float32 (default float64; the paper's problem is ill-conditioned)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, text in COMMANDS.items():
        p = sub.add_parser(name, help=text, description=text, formatter_class=_Formatter)
        _ADDERS[name](p)
    return parser
