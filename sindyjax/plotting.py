"""Figures shared by the command line and the notebooks (matplotlib)."""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import SymLogNorm

__all__ = ["plot_inputs", "plot_states", "plot_xi"]

STATE_LABELS = (
    "x1: x (m)", "x2: y (m)", "x3: z (m, down)", "x4: yaw (rad)", "x5: pitch (rad)",
    "x6: roll (rad)", "x7: vx (m/s)", "x8: vy (m/s)", "x9: vz (m/s)", "x10: p (rad/s)",
    "x11: q (rad/s)", "x12: r (rad/s)",
)  # fmt: skip
INPUT_LABELS = ("beta1: body-z force (N, < 0 lifts)", "beta2: roll torque (N m)",
                "beta3: pitch torque (N m)", "beta4: yaw torque (N m)")  # fmt: skip


def plot_inputs(flight, title: str = "Inputs (held between samples)"):
    """The four inputs against time (the paper's Fig 4). Returns the matplotlib figure."""
    t, beta = np.asarray(flight.t), np.asarray(flight.beta)
    fig, axes = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
    for j, ax in enumerate(axes):
        ax.step(t, beta[:, j], where="post", lw=0.8)
        ax.set_ylabel(INPUT_LABELS[j], fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_states(flights: Mapping[str, object] | object, title: str = "States"):
    """The twelve states against time, one panel each; pass ``{label: flight}`` to overlay."""
    if not isinstance(flights, Mapping):
        flights = {"": flights}
    fig, axes = plt.subplots(4, 3, figsize=(11, 8), sharex=True)
    for label, fl in flights.items():
        t, x = np.asarray(fl.t), np.asarray(fl.x)
        for j, ax in enumerate(axes.T.ravel()):
            ax.plot(t, x[:, j], lw=0.9, label=label or None)
    for j, ax in enumerate(axes.T.ravel()):
        ax.set_title(STATE_LABELS[j], fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    if any(flights):
        axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_xi(xis: Mapping[str, np.ndarray], candidate_names=None, title: str = "Xi"):
    """Heatmaps of signed coefficients, one panel per entry of ``xis``.

    Colour is ``sign(Xi) log10 |Xi|`` on a diverging map (red positive, blue negative, one
    symmetric-log scale shared by the panels, so magnitudes spanning decades stay readable);
    exact zeros are left light grey. Rows are candidates, columns equations.
    """
    arrays = [np.asarray(v, dtype=float) for v in xis.values()]
    nz = np.concatenate([np.abs(a[a != 0]) for a in arrays])
    lo, hi = (float(nz.min()), float(nz.max())) if nz.size else (1.0, 10.0)
    norm = SymLogNorm(linthresh=lo, linscale=0.2, vmin=-hi, vmax=hi, base=10)
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="#eeeeee")
    q = arrays[0].shape[0]
    names = list(candidate_names or [f"f{i + 1}" for i in range(q)])
    width = 2.0 + 3.2 * len(arrays) + 0.06 * max(len(n) for n in names)
    fig, axes = plt.subplots(1, len(arrays), figsize=(width, 5.6), squeeze=False)
    im = None
    for k, (ax, label, xi) in enumerate(zip(axes[0], xis, arrays, strict=True)):
        im = ax.imshow(np.where(xi != 0, xi, np.nan), cmap=cmap, norm=norm, aspect="auto")
        ax.set_title(f"{label}: {np.count_nonzero(xi)} nonzeros", fontsize=9)
        ax.set_xticks(range(xi.shape[1]), [str(j + 1) for j in range(xi.shape[1])], fontsize=7)
        ax.set_xlabel("equation (state derivative x1'..x12')", fontsize=8)
        ax.set_yticks(range(q), names if k == 0 else [""] * q, fontsize=7)
        if k == 0:
            ax.set_ylabel("candidate function", fontsize=8)
        ax.set_xticks(np.arange(-0.5, xi.shape[1]), minor=True)
        ax.set_yticks(np.arange(-0.5, q), minor=True)
        ax.grid(which="minor", color="white", lw=0.5)
        ax.tick_params(which="minor", length=0)
    decades = np.arange(np.ceil(np.log10(lo)), np.floor(np.log10(hi)) + 1)
    decades = decades[:: max(1, int(np.ceil(len(decades) / 5)))]
    ticks = [*(-(10.0 ** decades[::-1])), *(10.0**decades)]
    bar = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85, pad=0.02, ticks=ticks)
    bar.ax.tick_params(labelsize=7)
    bar.set_label("coefficient (signed, symmetric log scale; grey = 0)", fontsize=8)
    fig.suptitle(title)
    return fig
