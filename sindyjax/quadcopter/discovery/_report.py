"""Frozen result types of the discrepancy workflow and their printed and JSON forms."""

from __future__ import annotations

import dataclasses
import math
import os

import jax.numpy as jnp
import numpy as np

from ..._status import Status, status_name
from ...data import Flight
from ...discrepancy import EffectEvidence
from ...discrepancy._evidence import _num, _reading
from ...model import SINDyModel
from ._rows import as_flight
from ._signals import Nominal, Signals

__all__ = ["DiscoveryReport"]


@dataclasses.dataclass(frozen=True, eq=False)
class DiscoveryReport:
    """What :func:`discover` found, named, rejected and left unexplained.

    Attributes:
        discrepancy: the nominal model disagrees with the data (an equation fails the
            whiteness test or an effect was named).
        equations: 1-based equations where the nominal model disagrees.
        effects: the named effects (:class:`EffectEvidence`), in selection order.
        tested: evidence for every testable effect at its last test (named ones included).
        rejected: candidates that passed the statistics but were not named, with the reason
            (implausible reading, setting at its range's edge, non-causal filter, too small a
            share of the held-out improvement).
        not_testable: ``[{"name", "reason"}]`` effects that this log cannot test (e.g. the
            rotor gyroscopic effect without rotor speeds, ground effect far from the ground).
        unexplained: 1-based equations that still disagree after adding the named effects.
        processing: what the log's processing was found to be, each
            ``{"kind": "derivative processing" | "non-causal smoothing", "evidence", "action",
            ...}``, stated once at the top of the summary and in the JSON.
        notes: plain-language cautions (e.g. a derivative-smoothing artefact that looks like
            a motor lag).
        identifiability: ``[{"equation", "terms", "correlation", "why"}]`` coefficient pairs
            this flight cannot separate, and ``{..., "excited": False}`` (``correlation``
            ``None``, every template column in ``columns``) for each equation the flight does
            not excite (its left-hand side is round-off).
        physical: ``{"mass", "inertia", "gravity", "effects"}``: the augmented model's
            vehicle constants and effect readings, each ``(value, std, unit)``, with an
            ``identified`` flag for the vehicle constants.
        gap_before, gap_after: the short-horizon simulation gap of the nominal and the
            augmented model on the training flight (see :func:`simulation_gap`).
        validation: ``{"gap_before", "gap_after"}`` on the held-out flight, or ``None``.
        residual_before, residual_after: per-equation normalised residual (12,) on the
            training flight (RMS residual / std of the regression target).
        validation_residual: ``{"before", "after"}`` per-equation on the held-out flight.
        find_before, find_after: per-equation whiteness statistics (:func:`whiteness_test`).
        location: per disagreeing equation: located time segments, time share, regime
            enrichments and the dominant regime.
        nominal: vehicle constants read off the nominal refit.
        nominal_model, model: the nominal and augmented :class:`~sindyjax.SINDyModel`; their
            inputs are :meth:`model_inputs` of a flight.
        mode: ``"derivatives"`` (logged dx) or ``"integral"`` (held-input integral rows).
        settings: ``{effect: setting}`` of the augmented model.
        rules: the decision rules and their numbers (:class:`~._select.Rules` as a dict).
        traces: arrays for the figures (time, residuals, smoothed residuals, simulations).
        flights: one ``{"samples", "duration_s", "start_s"}`` per training flight; with
            several, the times in ``traces`` and ``location`` are on their joined clock (each
            flight starting one step after the previous one ends, at ``start_s``).
    """

    discrepancy: bool
    equations: list[int]
    effects: tuple[EffectEvidence, ...]
    tested: tuple[EffectEvidence, ...]
    rejected: tuple[EffectEvidence, ...]
    not_testable: tuple[dict, ...]
    unexplained: list[int]
    notes: tuple[str, ...]
    identifiability: tuple[dict, ...]
    physical: dict
    gap_before: float
    gap_after: float
    validation: dict | None
    residual_before: np.ndarray
    residual_after: np.ndarray
    validation_residual: dict | None
    find_before: tuple[dict, ...]
    find_after: tuple[dict, ...]
    location: dict
    nominal: Nominal
    nominal_model: SINDyModel
    model: SINDyModel
    mode: str
    settings: dict
    rules: dict = dataclasses.field(default_factory=dict)
    traces: dict = dataclasses.field(repr=False, default_factory=dict)
    _effects: tuple = dataclasses.field(repr=False, default=())
    _rotor_radius: float = dataclasses.field(repr=False, default=0.033)
    processing: tuple[dict, ...] = ()
    flights: tuple[dict, ...] = ()

    @property
    def status(self) -> Status:
        """``Status.diverged`` if a simulation behind a gap left the float range, else successful.

        Naming an effect or leaving equations unexplained is a finding, not a failure; the
        status only says whether the gaps the report prints could be computed.
        """
        gaps = [self.gap_before, self.gap_after, *(self.validation or {}).values()]
        ok = all(g is not None and math.isfinite(g) for g in gaps)
        return Status.successful if ok else Status.diverged

    @property
    def named(self) -> list[str]:
        """Names of the named effects."""
        return [e.name for e in self.effects]

    def model_inputs(self, flight: Flight) -> np.ndarray:
        """The held input signals ``(m, p)`` of :attr:`model` for a flight (beta, then aux).

        Aux signals are the interval means used by the gap's simulation, so
        ``model.simulate(x0, flight.t, report.model_inputs(flight))`` reproduces it.
        """
        flight = as_flight(flight, "flight")
        sig = Signals(
            np.asarray(flight.t),
            np.asarray(flight.x),
            np.asarray(flight.beta),
            None if flight.u is None else np.asarray(flight.u),
            self._rotor_radius,
            interval_average=True,
            for_simulation=True,
        )
        parts = [sig.beta]
        for e in self._effects:
            if e.name in self.settings and e.aux is not None:
                parts.append(np.asarray(e.aux(sig, self.settings[e.name])))
        return np.concatenate(parts, axis=1)

    def refine(self, flight: Flight | str | os.PathLike, **options):
        """Trajectory refinement of the augmented :attr:`model` (an optional polish).

        Runs :func:`sindyjax.refine` (multiple shooting through diffrax, Levenberg-Marquardt) on
        ``flight`` with the model's own held inputs (:meth:`model_inputs`), keeping its
        structure: only the nonzero coefficients are free.

        Args:
            flight: the flight to match (usually the training flight).
            **options: passed to :func:`sindyjax.refine` (``window``, ``max_iter``...).

        Returns:
            The :class:`~sindyjax.model.RefineResult` (``xi``, ``stderr``, ``loss``,
            ``status``); ``SINDyModel(result.xi, report.model.library)`` is the refined model.
        """
        # Imported at first use: refinement pulls in diffrax, optimistix, optax and lineax
        # (about 0.5 s after JAX, python -X importtime), which discovery itself never runs.
        from ...model import refine

        flight = as_flight(flight, "flight")
        inputs = jnp.asarray(self.model_inputs(flight))
        target = Flight(jnp.asarray(flight.t), jnp.asarray(flight.x), inputs)
        return refine(target, self.model, np.asarray(self.model.xi) != 0, **options)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (the ``sindyjax discover --json`` schema)."""
        return {
            "status": status_name(self.status),
            "discrepancy": bool(self.discrepancy),
            "equations": [int(e) for e in self.equations],
            "effects": [e.to_dict() for e in self.effects],
            "rejected": [e.to_dict() for e in self.rejected],
            "unexplained": [int(e) for e in self.unexplained],
            "not_testable": list(self.not_testable),
            "notes": list(self.notes),
            "processing": [dict(p) for p in self.processing],
            "flights": [dict(f) for f in self.flights],
            "identifiability": list(self.identifiability),
            "physical": _physical_json(self.physical),
            "rules": dict(self.rules),
            "gap_before": _num(self.gap_before),
            "gap_after": _num(self.gap_after),
            "validation": None
            if self.validation is None
            else {k: _num(v) for k, v in self.validation.items()},
            "simulation_error_metric": (
                "per state x1..x12: RMS short-horizon simulation error / std of the state"
            ),
            "gap_metric": (
                "RMS over windows, samples and states x7..x12 of the short-horizon open-loop "
                f"simulation error ({self.traces.get('horizon', float('nan')):.3g} s windows "
                "from the logged state, logged held inputs), each state divided by its standard "
                "deviation over the flight: 1.0 = as large as the signal"
            ),
            "simulation_error": {
                k: [_num(v) for v in self.traces[key][i]]
                for key, pre in (("per_state", "train"), ("val_per_state", "validation"))
                if key in self.traces
                for i, k in ((0, f"{pre}_before"), (1, f"{pre}_after"))
            },
            "residual_before": [_num(v) for v in self.residual_before],
            "residual_after": [_num(v) for v in self.residual_after],
            "validation_residual": None
            if self.validation_residual is None
            else {k: [_num(v) for v in vals] for k, vals in self.validation_residual.items()},
            "tested": [e.to_dict() for e in self.tested],
            "location": self.location,
            "nominal": {
                "mass": self.nominal.mass,
                "inertia": list(self.nominal.inertia),
                "gravity": self.nominal.gravity,
            },
            "mode": self.mode,
            "rotor_radius": float(self._rotor_radius),
        }

    def _verdict_lines(self) -> list[str]:
        if not self.discrepancy:
            return [
                "No discrepancy: the refitted paper model explains the flight to the noise "
                "floor in every equation; no effect is named."
            ]
        lines = [
            "Discrepancy in equation(s) "
            + ", ".join(str(e) for e in self.equations)
            + f" (rows: {self.mode})."
        ]
        for eq, loc in self.location.items():
            segs = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in loc["segments"][:4]) or "spread"
            reg = loc.get("dominant_regime") or "no particular regime"
            lines.append(f"  eq {eq}: located at {segs}; {reg}")
        return lines

    def _physical_lines(self) -> list[str]:
        lines = []
        for key, label in (("mass", "mass"), ("gravity", "gravity")):
            if key in self.physical:
                v, s, unit, ok = self.physical[key]
                flag = "" if ok else "  (NOT identified by this flight)"
                lines.append(f"  {label} = {v:.4g} +- {s:.2g} {unit}{flag}")
        for i, (v, s, unit, ok) in enumerate(self.physical.get("inertia", ())):
            flag = "" if ok else "  (NOT identified by this flight)"
            lines.append(f"  I_{'xyz'[i]}{'xyz'[i]} = {v:.4g} +- {s:.2g} {unit}{flag}")
        return lines

    def summary(self) -> str:
        """A printable report: verdict; named, rejected (with reason), unexplained; gaps."""
        lines = [
            f"Processing: {p['kind']} ({p['evidence']}); {p['action']}." for p in self.processing
        ]
        if len(self.flights) > 1:
            total = sum(f["duration_s"] for f in self.flights)
            lines.append(
                f"Data: {len(self.flights)} flights, {total:.4g} s in all (rows built flight by "
                "flight; times below on the flights' joined clock)."
            )
        lines += self._verdict_lines()
        for e in self.effects:
            lines.append(
                f"Named: {e.name} in eqs {list(e.equations)}  (evidence {e.evidence:.4g}, "
                f"p = {e.p_value:.2g}, CV gain {100 * e.cv_gain:.1f}%, "
                f"{100 * e.explainable_gain:.0f}% of the explainable, "
                f"{100 * e.size:.2g}% of the signal)"
            )
            lines += e.together_lines()
            lines += e.reading_lines()
            if e.caveat:
                lines.append(f"  Caveat: {e.caveat}.")
        for e in self.rejected:
            lines.append(f"Rejected: {e.name} in eqs {list(e.equations)}: {e.reason}.")
        if self.unexplained:
            lines.append(
                "Unexplained discrepancy (no catalogued effect explains it) in eq(s) "
                + ", ".join(str(e) for e in self.unexplained)
                + "."
            )
        elif self.discrepancy:
            lines.append("Unexplained: none (every disagreeing equation is explained).")
        for nt in self.not_testable:
            lines.append(f"Not testable: {nt['name']} ({nt['reason']}).")
        lines += [f"Note: {n}" for n in self.notes]
        for item in self.identifiability:
            label = "Not separable" if item.get("excited", True) else "Not excited"
            lines.append(f"{label} (eq {item['equation']}): {item['why']}")
        lines.append("Augmented model's vehicle constants:")
        lines += self._physical_lines()
        lines.append(f"Gap (training):   {self.gap_before:.4f} -> {self.gap_after:.4f}")
        if self.validation is not None:
            lines.append(
                f"Gap (validation): {self.validation['gap_before']:.4f} -> "
                f"{self.validation['gap_after']:.4f}"
            )
        return "\n".join(lines)

    def print(self) -> None:
        """Print :meth:`summary`."""
        print(self.summary())


def _physical_json(physical: dict) -> dict:
    out = {}
    for key in ("mass", "gravity"):
        if key in physical:
            v, s, unit, ok = physical[key]
            out[key] = {**_reading(v, s, unit), "identified": bool(ok)}
    if "inertia" in physical:
        out["inertia"] = [
            {**_reading(v, s, unit), "identified": bool(ok)}
            for v, s, unit, ok in physical["inertia"]
        ]
    out["effects"] = {
        name: {q: _reading(*val) for q, val in reading.items()}
        for name, reading in physical.get("effects", {}).items()
    }
    return out
