"""Flight logs: the one CSV schema (and NPZ) used by every sindyjax command.

Schema: a header row, then one row per sample. Required columns ``t``, ``x1``..``x12``,
``beta1``..``beta4``; optional ``u1``..``u4`` (rotor speeds, rad/s) and ``dx1``..``dx12``
(measured derivatives). Any column order; extra columns are ignored. SI units, radians, NED axes
(z down), ``beta1`` the body-z force (negative when thrusting up, hover ``-m g``).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from ._flight import Flight

__all__ = ["REQUIRED_COLUMNS", "OPTIONAL_COLUMNS", "load_flight", "save_flight", "flight_columns"]

STATE_COLS = tuple(f"x{i}" for i in range(1, 13))
BETA_COLS = tuple(f"beta{i}" for i in range(1, 5))
U_COLS = tuple(f"u{i}" for i in range(1, 5))
DX_COLS = tuple(f"dx{i}" for i in range(1, 13))
REQUIRED_COLUMNS = ("t",) + STATE_COLS + BETA_COLS
OPTIONAL_COLUMNS = U_COLS + DX_COLS


def flight_columns(flight: Flight) -> dict[str, np.ndarray]:
    """The flight as a mapping from schema column names to 1-D NumPy arrays."""
    cols = {"t": np.asarray(flight.t)}
    x, b = np.asarray(flight.x), np.asarray(flight.beta)
    if x.ndim != 2 or x.shape[1] != 12 or b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(
            "the log schema is for one quadcopter flight: x must be (m, 12) and beta (m, 4); "
            f"got {x.shape} and {b.shape} (index a batch with flight[i] first)."
        )
    cols.update({c: x[:, i] for i, c in enumerate(STATE_COLS)})
    cols.update({c: b[:, i] for i, c in enumerate(BETA_COLS)})
    if flight.u is not None:
        cols.update({c: np.asarray(flight.u)[:, i] for i, c in enumerate(U_COLS)})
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


def _read_csv(path: Path) -> tuple[dict[str, np.ndarray], list[str]]:
    text = path.read_text()
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ValueError(f"{path}: the file is empty; expected a header row.") from None
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise ValueError(f"{path}: duplicated column(s) {dup} in the header.")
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
    return cols, header


def _suggest(missing: str, present: list[str]) -> str:
    import difflib

    lower = {p.strip().lower(): p for p in present}
    if missing.lower() in lower:
        close = [lower[missing.lower()]]
    else:
        close = [lower[c] for c in difflib.get_close_matches(missing.lower(), list(lower), n=1)]
    return f" (found {close[0]!r}: rename it to {missing!r})" if close else ""


def load_flight(path: str | os.PathLike) -> Flight:
    """Read a flight log (``.csv`` or ``.npz``) in the sindyjax schema.

    Args:
        path: the log file.

    Returns:
        A :class:`Flight` (float64 NumPy-backed arrays; ``u``/``dx`` ``None`` if absent).

    Raises:
        ValueError: naming the column (and row) for a missing or misnamed required column, a
            partial optional group (e.g. ``u1..u3`` without ``u4``), a non-numeric, NaN or
            infinite value, or times that are not strictly increasing.
        FileNotFoundError: if the file does not exist.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"flight log {path} does not exist.")
    if path.suffix.lower() == ".npz":
        with np.load(path) as z:
            cols = {k: np.asarray(z[k], dtype=float).reshape(-1) for k in z.files}
        present = list(cols)
    else:
        cols, present = _read_csv(path)
    for name in REQUIRED_COLUMNS:
        if name not in cols:
            raise ValueError(
                f"{path}: required column {name!r} is missing{_suggest(name, present)}. "
                f"Required: t, x1..x12, beta1..beta4."
            )
    m = cols["t"].shape[0]
    for group in (U_COLS, DX_COLS):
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
                f"{path}: column {name!r}, data row {bad[0] + 1}: value {vals[bad[0]]} is not "
                "finite; remove or repair that sample."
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
            f"(t = {t[i + 1]!r} after {t[i]!r}); sort the samples and drop repeated times."
        )
    x = np.column_stack([cols[c] for c in STATE_COLS])
    beta = np.column_stack([cols[c] for c in BETA_COLS])
    u = np.column_stack([cols[c] for c in U_COLS]) if U_COLS[0] in cols else None
    dx = np.column_stack([cols[c] for c in DX_COLS]) if DX_COLS[0] in cols else None
    return Flight(t=t, x=x, beta=beta, u=u, dx=dx)
