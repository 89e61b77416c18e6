"""``sindyjax reproduce``: the paper's Sections 3-4 on the built-in simulator."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..quadcopter import paper_model, run_paper_experiment
from ..quadcopter._library import PAPER_NAMES
from ._common import Progress, report_status, write_json
from ._io import write_with

__all__ = ["run"]


def _print_xi(label: str, xi: np.ndarray) -> None:
    print(f"\n{label} Xi (rows f1..f16, columns equations 1..12), {np.count_nonzero(xi)} nonzeros:")
    for i, row in enumerate(xi):
        cells = " ".join(f"{v:10.4g}" if v != 0 else f"{'0':>10}" for v in row)
        print(f"  f{i + 1:<3d}{cells}")


def _report(args, exp, elapsed: float) -> None:
    print(
        f"sindyjax reproduce: {args.flights} simulated flights of {exp.flight.n_samples} samples "
        f"(T = 5 ms, climb to 1.5 m, excitation on beta1..beta4), derivative noise "
        f"{args.noise:g}, state noise {args.state_noise:g} (relative to each channel's std), "
        f"lambda = {args.threshold:g}, 10 iterations  [{elapsed:.1f} s]"
    )
    _print_xi("True", exp.true_xi)
    for which, xi in (("classical", exp.classical_xi), ("masked", exp.masked_xi)):
        listing = "A1" if which == "classical" else "A3"
        _print_xi(f"{which.capitalize()} SINDy (Listing {listing})", xi)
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


def _short_names() -> list[str]:
    """Candidate labels for the heatmap's y axis (f8..f10 shortened; see PAPER_NAMES)."""
    short = {7: "b1 (thrust, x)", 8: "b1 (thrust, y)", 9: "b1 c5 c6 (thrust, z)"}
    return [f"f{i + 1}: {short.get(i, n)}" for i, n in enumerate(PAPER_NAMES)]


def _figures(args, exp) -> list[Path]:
    # Imported here: matplotlib and pyplot take about 0.3 s to import, which
    # `reproduce --no-figures` does not need. Agg before pyplot: no display is used.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plotting import plot_inputs, plot_states, plot_xi

    out = Path(args.out)
    figs = {
        "inputs.png": plot_inputs(exp.flight, "Inputs beta1..beta4 of the headline flight"),
        "states.png": plot_states(exp.clean_flight, "States of the headline flight"),
        "xi.png": plot_xi(
            {"true": exp.true_xi, "classical": exp.classical_xi, "masked": exp.masked_xi},
            _short_names(),
            f"Identified Xi at lambda = {args.threshold:g} (headline flight)",
        ),
    }
    paths = []
    for name, fig in figs.items():
        write_with(out / name, lambda tmp, fig=fig: fig.savefig(tmp, dpi=110))
        plt.close(fig)
        paths.append(out / name)
    return paths


def run(args: argparse.Namespace) -> int:
    """Run the experiment, print the report, write figures and JSON."""
    stages = ["simulate and fit"] + ([] if args.no_figures else ["figures"])
    with Progress(stages, args.quiet, "sindyjax reproduce") as bar:
        bar.next(f"simulate {args.flights} flights, fit classical and masked SINDy")
        t0 = time.perf_counter()
        exp = run_paper_experiment(
            args.seed,
            derivative_noise=args.noise,
            state_noise=args.state_noise,
            threshold=args.threshold,
            n_flights=args.flights,
        )
        elapsed = time.perf_counter() - t0
        report = exp.to_dict()
        paths = []
        if not args.no_figures:
            bar.next("figures")
            paths = _figures(args, exp)
    report_status(report["status"])
    if args.json:
        write_json(args.json, report)
    if not args.quiet:
        _report(args, exp, elapsed)
        if paths:
            print(f"figures: {', '.join(map(str, paths))}")
        if args.json:
            print(f"results: {args.json}")
    return 0
