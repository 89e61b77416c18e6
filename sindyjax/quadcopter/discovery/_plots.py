"""Figures of a :class:`~sindyjax.discrepancy.DiscoveryReport` (matplotlib)."""

from __future__ import annotations

import numpy as np

from .._library import STATE_NAMES

__all__ = ["plot_residuals", "plot_trajectories"]


def plot_residuals(report, equations=None, ax=None):
    """Residual over time per equation, before and after, with the located region shaded.

    Args:
        report: a :class:`DiscoveryReport`.
        equations: 1-based equations to show (default: those that disagree, else 7-12).
        ax: optional sequence of matplotlib axes, one per equation.

    Returns:
        The matplotlib figure.
    """
    # Deferred on purpose: matplotlib is needed only for figures, and importing it (about
    # 0.5 s, and a backend choice) must not be a cost of ``import sindyjax``.
    import matplotlib.pyplot as plt

    eqs = list(equations) if equations is not None else (report.equations or list(range(7, 13)))
    if ax is None:
        fig, ax = plt.subplots(len(eqs), 1, figsize=(8, 1.8 * len(eqs) + 0.6), sharex=True)
        ax = np.atleast_1d(ax)
    else:
        ax = np.atleast_1d(ax)
        fig = ax[0].figure
    tr = report.traces
    t = tr["t"]
    for a, eq in zip(ax, eqs, strict=True):
        j = eq - 1
        a.plot(t, tr["resid_after"][:, j], color="C0", lw=0.6, alpha=0.6, label="after")
        a.plot(t, tr["resid_before"][:, j], color="0.45", lw=0.5, label="nominal residual")
        if eq in tr["smooth"]:
            smooth, level = tr["smooth"][eq]
            a.plot(t, smooth, color="C3", lw=1.2, label="smoothed (50 ms)")
            a.axhline(level, color="C3", ls=":", lw=0.8)
            a.axhline(-level, color="C3", ls=":", lw=0.8)
        for t0, t1 in report.location.get(eq, {}).get("segments", []):
            a.axvspan(t0, t1, color="C1", alpha=0.2, lw=0)
        verdict = "disagrees" if eq in report.equations else "agrees"
        if eq in report.unexplained:
            verdict = "unexplained"
        a.set_ylabel(f"eq {eq}\n({verdict})", fontsize=8)
    ax[0].legend(fontsize=7, ncol=3, loc="upper right")
    ax[-1].set_xlabel("t [s]  (shaded: located discrepancy)")
    fig.tight_layout()
    return fig


def plot_trajectories(report, states=(7, 9, 10, 12), validation=True, ax=None):
    """Logged states and the short-horizon simulations of the nominal and augmented models.

    Args:
        report: a :class:`DiscoveryReport`.
        states: 1-based states to show.
        validation: show the held-out flight (when the report has one).
        ax: optional axes, one per state.

    Returns:
        The matplotlib figure.
    """
    # Deferred on purpose: matplotlib is needed only for figures, and importing it (about
    # 0.5 s, and a backend choice) must not be a cost of ``import sindyjax``.
    import matplotlib.pyplot as plt

    tr = report.traces
    use_val = validation and "val_sims" in tr
    sims = tr["val_sims"] if use_val else tr["sims"]
    logged = tr["val_logged"] if use_val else tr["logged"]
    starts = tr["val_starts"] if use_val else tr["starts"]
    t = tr["val_t"] if use_val else tr["sim_t"]
    h = logged.shape[1]
    if ax is None:
        fig, ax = plt.subplots(len(states), 1, figsize=(8, 1.8 * len(states) + 0.6), sharex=True)
        ax = np.atleast_1d(ax)
    else:
        ax = np.atleast_1d(ax)
        fig = ax[0].figure
    for a, s in zip(ax, states, strict=True):
        j = s - 1
        for w, st in enumerate(starts):
            tt = t[st : st + h]
            lab = w == 0
            a.plot(tt, logged[w, :, j], color="k", lw=1.0, label="logged" if lab else None)
            a.plot(tt, sims[0, w, :, j], color="C3", lw=0.9, label="nominal" if lab else None)
            a.plot(
                tt,
                sims[1, w, :, j],
                color="C0",
                lw=0.9,
                ls="--",
                label="augmented" if lab else None,
            )
        a.set_ylabel(STATE_NAMES[j])
    which = "held-out" if use_val else "training"
    ax[0].set_title(
        f"{which} flight: {tr['horizon']:.2g} s open-loop windows from the logged state", fontsize=9
    )
    ax[0].legend(fontsize=7, ncol=3, loc="upper right")
    ax[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig
