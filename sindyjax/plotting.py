"""Figures shared by the command line and the notebooks (matplotlib)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = ["plot_inputs", "plot_states", "plot_xi"]

STATE_LABELS = (
    "x1: x (m)", "x2: y (m)", "x3: z (m, down)", "x4: yaw (rad)", "x5: pitch (rad)",
    "x6: roll (rad)", "x7: vx (m/s)", "x8: vy (m/s)", "x9: vz (m/s)", "x10: p (rad/s)",
    "x11: q (rad/s)", "x12: r (rad/s)",
)  # fmt: skip
INPUT_LABELS = ("beta1: force (N)", "beta2: roll torque (N m)", "beta3: pitch torque (N m)",
                "beta4: yaw torque (N m)")  # fmt: skip


def plot_inputs(flight, title: str = "Inputs (held between samples)"):
    """The four inputs against time (the paper's Fig 4). Returns the matplotlib figure."""
    import matplotlib.pyplot as plt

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
    import matplotlib.pyplot as plt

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
    """Heatmaps of ``log10 |Xi|`` (zeros left blank), one panel per entry of ``xis``."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(xis), figsize=(4.2 * len(xis), 5.2), squeeze=False)
    vals = [np.abs(np.asarray(v)) for v in xis.values()]
    nz = np.concatenate([v[v > 0] for v in vals]) if any((v > 0).any() for v in vals) else [1.0]
    vmin, vmax = np.log10(np.min(nz)), np.log10(np.max(nz))
    im = None
    for ax, (label, xi) in zip(axes[0], xis.items(), strict=True):
        a = np.abs(np.asarray(xi))
        img = np.where(a > 0, np.log10(np.where(a > 0, a, 1.0)), np.nan)
        im = ax.imshow(img, cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto")
        ax.set_title(f"{label}: {np.count_nonzero(a)} nonzeros", fontsize=9)
        ax.set_xticks(range(a.shape[1]), [str(i + 1) for i in range(a.shape[1])], fontsize=7)
        ax.set_xlabel("equation")
        names = candidate_names or [f"f{i + 1}" for i in range(a.shape[0])]
        ax.set_yticks(range(a.shape[0]), names, fontsize=7)
    fig.colorbar(im, ax=axes[0].tolist(), label="log10 |Xi|", shrink=0.8)
    fig.suptitle(title)
    return fig
