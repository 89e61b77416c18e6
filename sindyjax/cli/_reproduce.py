"""``sindyjax reproduce``: the paper's Sections 3-4 on the built-in simulator."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``sindyjax reproduce``."""
    p.add_argument("--out", default="reproduce_out", help="directory for the PNG figures")
    p.add_argument("--json", default=None, help="write the results as JSON to this file")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the headline flight")
    p.add_argument(
        "--noise",
        type=float,
        default=0.01,
        help="derivative noise relative to each channel's std (default 0.01 = 1%%)",
    )
    p.add_argument("--state-noise", type=float, default=0.0, help="relative state noise")
    p.add_argument("--threshold", type=float, default=1e-3, help="STLSQ lambda (paper: 1e-3)")
    p.add_argument("--flights", type=int, default=20, help="flights for the statistics")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _print_xi(label: str, xi: np.ndarray) -> None:
    print(f"\n{label} Xi (rows f1..f16, columns equations 1..12), {np.count_nonzero(xi)} nonzeros:")
    with np.printoptions(precision=4, suppress=False, linewidth=200):
        for i, row in enumerate(xi):
            cells = " ".join(f"{v:10.4g}" if v != 0 else f"{'0':>10}" for v in row)
            print(f"  f{i + 1:<3d}{cells}")


def run(args: argparse.Namespace) -> int:
    """Run the experiment, print the report, write figures and JSON."""
    from .._paper import run_paper_experiment
    from ..model import paper_model

    for name in ("noise", "state_noise", "threshold"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be non-negative.")
    t0 = time.perf_counter()
    exp = run_paper_experiment(
        args.seed,
        derivative_noise=args.noise,
        state_noise=args.state_noise,
        threshold=args.threshold,
        n_flights=args.flights,
    )
    elapsed = time.perf_counter() - t0
    print(
        f"sindyjax reproduce: {args.flights} simulated flights of {exp.flight.n_samples} samples "
        f"(T = 5 ms, climb to 1.5 m, excitation on beta1..beta4), derivative noise "
        f"{args.noise:g}, state noise {args.state_noise:g} (relative to each channel's std), "
        f"lambda = {args.threshold:g}, 10 iterations  [{elapsed:.1f} s]"
    )
    _print_xi("True", exp.true_xi)
    for which, xi in (("classical", exp.classical_xi), ("masked", exp.masked_xi)):
        _print_xi(
            f"{which.capitalize()} SINDy (Listing {'A1' if which == 'classical' else 'A3'})", xi
        )
        print(f"\n{which.capitalize()} SINDy, identified equations:")
        for line in paper_model(xi).equations(precision=4):
            print("  " + line)
    print(f"\nHeadline flight (seed {args.seed}):")
    for which in ("classical", "masked"):
        m = exp.metrics(which)
        print(
            f"  {which:9s}: {m['n_terms']:3d} terms (true 16), precision {m['precision']:.3f}, "
            f"recall {m['recall']:.3f}, exact support {m['exact']}, "
            f"rel. Frobenius error {m['relative_frobenius']:.2e}, "
            f"median/worst coefficient error {m['median_relative']:.2e}/{m['max_relative']:.2e}"
        )
    print(f"Over {args.flights} flights:")
    for which in ("classical", "masked"):
        s = exp.statistics(which)
        print(
            f"  {which:9s}: nonzeros {s['nonzeros_mean']:.1f} (min {s['nonzeros_min']}, max "
            f"{s['nonzeros_max']}), exact support in {100 * s['exact_support_rate']:.0f}%, "
            f"median rel. Frobenius error {s['relative_frobenius_median']:.2e}, worst "
            f"coefficient error median {s['worst_coefficient_error_median']:.2e} / max "
            f"{s['worst_coefficient_error_max']:.2e}"
        )
    if not args.no_figures:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from ..plotting import plot_inputs, plot_states, plot_xi

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        figs = {
            "inputs.png": plot_inputs(exp.flight, "Inputs beta1..beta4 (cf. the paper's Fig 4)"),
            "states.png": plot_states(exp.clean_flight, "States of the headline flight"),
            "xi.png": plot_xi(
                {"true": exp.true_xi, "classical": exp.classical_xi, "masked": exp.masked_xi},
                [f"f{i + 1}" for i in range(16)],
                f"Identified Xi at lambda = {args.threshold:g}",
            ),
        }
        for name, fig in figs.items():
            fig.savefig(out / name, dpi=110)
            plt.close(fig)
        print(f"figures: {', '.join(str(out / n) for n in figs)}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(exp.to_dict(), indent=1) + "\n")
        print(f"results: {args.json}")
    return 0
