"""Frozen result types of the discrepancy engine: one candidate's evidence, a rows discovery."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["EffectEvidence", "RowsDiscovery"]


def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _reading(v, s, unit):
    return {"value": _num(v), "std": _num(s), "unit": unit}


@dataclasses.dataclass(frozen=True)
class EffectEvidence:
    """The evidence for one catalogued effect (named, rejected or not passing).

    Attributes:
        name: catalogue name.
        equations: 1-based equations its terms enter.
        named: whether the selection named it.
        wald: summed HAC Wald statistic of its group when added to the model of its step.
        dof: degrees of freedom of ``wald`` (plus one per profiled setting).
        p_value: chi-square tail of ``wald``.
        evidence: Schwarz-penalised evidence ``wald - dof ln(rows)`` (> 0 pays for itself).
        cv_gain: relative drop of the held-out (blocked CV) error of its equations,
            ``1 - CV_with / CV_without`` (materiality on the noise's scale: >= 3%, or
            ``size``).
        explainable_gain: share of the explainable held-out discrepancy it removes,
            ``(CV_without - CV_with) / (CV_without - CV_floor)`` with the saturated model's
            ``CV_floor`` (the rule needs >= 50%).
        size: held-out RMS it removes relative to its equations' signal RMS (materiality on
            the signal's scale: >= 1%, or ``cv_gain``).
        explained: share of the residual energy above the noise floor, in the disagreeing
            equations it enters, that it removes (``nan`` when none of them disagrees).
        share: share of its equations' held-out improvement over the nominal model that it
            carries (drop-one CV; named effects; the rule needs >= 10%).
        setting: polished setting (e.g. the motor time constant in s), or ``None``.
        setting_interval: 95% profile-likelihood interval of the setting, or ``None``.
        coefficients: ``{"term (eq j)": (value, std)}`` of the final refit (named effects).
        physical: ``{quantity: (value, std, unit)}`` (named and rejected effects).
        reason: why it was not named (empty when named).
        caveat: for a named effect, why its reading may be biased (empty when none).
        together: the candidate it was named together with, when neither passed alone
            (the pair step of :func:`~sindyjax.discrepancy.forward_select`), else empty.
    """

    name: str
    equations: tuple[int, ...]
    named: bool = False
    wald: float = 0.0
    dof: int = 0
    p_value: float = 1.0
    evidence: float = -math.inf
    cv_gain: float = 0.0
    explainable_gain: float = 0.0
    size: float = 0.0
    explained: float = math.nan
    share: float = math.nan
    setting: float | None = None
    setting_interval: tuple[float, float] | None = None
    coefficients: dict = dataclasses.field(default_factory=dict)
    physical: dict = dataclasses.field(default_factory=dict)
    reason: str = ""
    caveat: str = ""
    together: str = ""

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            "name": self.name,
            "equations": list(self.equations),
            "coefficients": {k: float(v[0]) for k, v in self.coefficients.items()},
            "coefficient_std": {k: _num(v[1]) for k, v in self.coefficients.items()},
            "physical": {k: _reading(*v) for k, v in self.physical.items()},
            "evidence": _num(self.evidence),
            "wald": _num(self.wald),
            "dof": int(self.dof),
            "p_value": _num(self.p_value),
            "cv_gain": _num(self.cv_gain),
            "explainable_gain": _num(self.explainable_gain),
            "size": _num(self.size),
            "explained": _num(self.explained),
            "share": _num(self.share),
            "setting": _num(self.setting) if self.setting is not None else None,
            "setting_interval": None
            if self.setting_interval is None
            else [_num(v) for v in self.setting_interval],
            "named": bool(self.named),
            "reason": self.reason,
            "caveat": self.caveat,
            "named_with": self.together or None,
        }

    def together_lines(self) -> list[str]:
        """The line saying it was named in a pair (empty when it passed alone)."""
        if not self.together:
            return []
        return [
            f"    named together with {self.together}: neither explains enough alone, the pair "
            "passes the rules at the family-wise level"
        ]

    def reading_lines(self) -> list[str]:
        """``quantity = value +- std unit`` lines of the physical reading."""
        out = []
        for k, (v, s, unit) in self.physical.items():
            sd = f" +- {s:.2g}" if s is not None and np.isfinite(s) else ""
            out.append(f"    {k} = {v:.4g}{sd} {unit}")
        if self.setting_interval is not None:
            lo, hi = self.setting_interval
            at = f" {self.setting:.4g}," if self.setting is not None else ""
            out.append(f"    setting{at} 95% interval: [{lo:.4g}, {hi:.4g}]")
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class RowsDiscovery:
    """Result of :func:`find_and_name`.

    Attributes:
        equations: 1-based equations whose nominal residual fails the whiteness test.
        named: the named candidate groups (:class:`EffectEvidence`, coefficients filled).
        tested: evidence of every candidate group at its last test.
        rejected: groups that passed the statistics but carried too small a share of the
            held-out improvement.
        unexplained: equations still failing after adding the named groups.
        find_before, find_after: per-equation whiteness statistics.
        residual_before, residual_after: per-equation RMS residual / std of the target.
    """

    equations: list[int]
    named: tuple[EffectEvidence, ...]
    tested: tuple[EffectEvidence, ...]
    unexplained: list[int]
    find_before: tuple[dict, ...]
    find_after: tuple[dict, ...]
    residual_before: np.ndarray
    residual_after: np.ndarray
    rejected: tuple[EffectEvidence, ...] = ()
