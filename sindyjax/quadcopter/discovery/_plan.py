"""The designed flight plan: waypoints, what it should resolve; printed, CSV and JSON forms."""

from __future__ import annotations

import csv
import dataclasses
import math
import os

import numpy as np

__all__ = ["ExperimentPlan", "PLAN_COLUMNS"]

#: Columns of a plan's CSV: time (s) from which each waypoint is held, NED position (m), yaw.
PLAN_COLUMNS = ("t", "x_ref", "y_ref", "z_ref", "yaw_ref")


def _fmt(v: float, pct: bool = False) -> str:
    if v is None or not math.isfinite(v):
        return "inf"
    return f"{100 * v:.2g}%" if pct else f"{v:.2g}"


@dataclasses.dataclass(frozen=True, eq=False)
class ExperimentPlan:
    """A flight plan from :func:`~sindyjax.design_experiment` and what it should resolve.

    Attributes:
        waypoints: ``(K, 5)`` rows ``t, x_ref, y_ref, z_ref, yaw_ref`` (NED, m, rad); each
            waypoint is held from its ``t`` until the next row's, the last until
            :attr:`duration`.
        duration: plan length in s.
        questions: the report's open questions (:class:`._design.Question`).
        unanswerable: ``{"name", "reason"}`` of what no flight plan can settle.
        predicted: ``{settling time: {question: statistics}}`` on the predicted flight.
        first: ``{question: statistics}`` of the flights the report was made from (same
            computation; all of them together when there were several).
        random: per random plan of the same length and limits, ``{question: statistics}``.
        seen: ``{settling time: {limit: extreme value}}`` on every predicted flight.
        limits: the limits the plan was designed under (and the box).
        settle: the settling times designed for.
        history: the design criterion at each optimisation step.
        flights: ``{settling time: Flight}`` predicted flights (for plots).
        answered: ``{question: bool}``: predicted to be answered at every settling time.
        rotor_radius: in m.
        n_flights: how many flights the report was made from.
    """

    waypoints: np.ndarray
    duration: float
    questions: tuple
    unanswerable: tuple
    predicted: dict
    first: dict
    random: list
    seen: dict
    limits: dict
    settle: tuple
    history: tuple
    flights: dict = dataclasses.field(repr=False, default_factory=dict)
    answered: dict = dataclasses.field(default_factory=dict)
    rotor_radius: float = 0.033
    n_flights: int = 1

    def reference(self, t) -> np.ndarray:
        """The held waypoint ``(n, 4)`` (x, y, z, yaw) at times ``t``."""
        t = np.atleast_1d(np.asarray(t, float))
        idx = np.clip(np.searchsorted(self.waypoints[:, 0], t, side="right") - 1, 0, None)
        return self.waypoints[idx, 1:]

    def to_csv(self, path: str | os.PathLike) -> None:
        """Write ``PLAN.csv`` with the columns :data:`PLAN_COLUMNS`."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(PLAN_COLUMNS)
            for row in self.waypoints:
                w.writerow([f"{v:.6g}" for v in row])

    def _key_stats(self, key: str) -> tuple[dict, dict, list]:
        worst = {}
        for st in self.settle:
            for k, v in self.predicted[st][key].items():
                if k in ("time_near_ground", "signal_share"):
                    worst[k] = min(worst.get(k, math.inf), v)
                elif k == "dof":
                    worst[k] = v
                else:
                    worst[k] = (
                        max(worst.get(k, -math.inf), v)
                        if k != "wald"
                        else min(worst.get(k, math.inf), v)
                    )
        return worst, self.first[key], [r[key] for r in self.random]

    def question_lines(self) -> list[str]:
        """One line per question: the plan's predicted statistic (worst over the settling
        times), the first flight's and the random plans' median."""
        lines = []
        for q in self.questions:
            key = q.kind if q.kind != "inertia" else f"inertia_{'xyz'[q.axis]}"
            p, f, rnd = self._key_stats(key)
            so_far = "first flight" if self.n_flights == 1 else f"the {self.n_flights} flights"
            mark = "yes" if self.answered.get(key) else "NOT predicted to be answered"

            def median(stat, rnd=rnd):
                return float(np.median([r[stat] for r in rnd])) if rnd else math.nan

            if q.kind == "ground_effect":
                med = median("g_e_std")
                text = (
                    f"{q.text}: {_fmt(p['time_near_ground'], True)} of the time within 3 rotor "
                    f"radii ({3 * self.rotor_radius:.3g} m); predicted standard error of g_e "
                    f"{_fmt(p['g_e_std'])}, {_fmt(p['signal_share'], True)} of the explained "
                    f"signal in eqs 7-9 at g_e = 1 ({so_far}: "
                    f"{_fmt(f['time_near_ground'], True)} near the ground, {_fmt(f['g_e_std'])}; "
                    f"random plans: {_fmt(med)})"
                )
            elif q.kind == "separate":
                med = median("p")
                text = (
                    f"{q.text}: predicted Wald {p['wald']:.3g} on {p['dof']} dof, p = "
                    f"{p['p']:.2g} ({so_far} p = {f['p']:.2g}; random plans: {med:.2g})"
                )
            elif q.kind == "mass":
                med = median("mass_relative_std")
                text = (
                    f"{q.text}: predicted relative standard error of the mass "
                    f"{_fmt(p['mass_relative_std'], True)}, correlation of 1/m and g "
                    f"{p['correlation']:+.3f} ({so_far} {_fmt(f['mass_relative_std'], True)},"
                    f" {f['correlation']:+.3f}; random plans: {_fmt(med, True)})"
                )
            else:
                med = median("inertia_relative_std")
                text = (
                    f"{q.text}: predicted relative standard error "
                    f"{_fmt(p['inertia_relative_std'], True)} ({so_far} "
                    f"{_fmt(f['inertia_relative_std'], True)}; random plans: {_fmt(med, True)})"
                )
            lines.append(f"  [{mark}] {text}")
        return lines

    def limit_lines(self) -> list[str]:
        """The extremes of the predicted flights against the limits."""
        seen = self.seen
        worst = {k: max(s[k] for s in seen.values()) for k in next(iter(seen.values()))}
        low = min(s["min_height"] for s in seen.values())
        lim = self.limits
        bx, by, zmax = lim["box"]
        return [
            f"  speed {worst['max_speed']:.2f} m/s (limit {lim['max_speed']:.2f}), tilt "
            f"{math.degrees(worst['max_tilt']):.1f} deg (limit "
            f"{math.degrees(lim['max_tilt']):.1f}), thrust {worst['max_thrust']:.2f} x hover "
            f"(limit {lim['max_thrust']:.2f})",
            f"  |x| <= {worst['max_abs_x']:.2f} m, |y| <= {worst['max_abs_y']:.2f} m (box "
            f"{bx:g} x {by:g}), height {low:.3f}-{worst['max_height']:.2f} m (limits "
            f"{lim['min_height']:.3f}-{zmax:g})",
        ]

    def within_limits(self, tolerance: float = 0.05) -> bool:
        """Every predicted flight within the limits (``tolerance``: relative slack)."""
        lim, (bx, by, zmax) = self.limits, self.limits["box"]
        s = 1.0 + tolerance
        for seen in self.seen.values():
            if (
                seen["max_speed"] > s * lim["max_speed"]
                or seen["max_tilt"] > s * lim["max_tilt"]
                or seen["max_thrust"] > s * lim["max_thrust"]
                or seen["min_height"] < lim["min_height"] / s
                or seen["max_abs_x"] > s * bx
                or seen["max_abs_y"] > s * by
                or seen["max_height"] > s * zmax
            ):
                return False
        return True

    def summary(self) -> str:
        """What the plan should resolve, the predicted statistics and the limits."""
        lines = [
            f"Flight plan: {len(self.waypoints)} waypoints over {self.duration:g} s (each held "
            f"{self.waypoints[1, 0] - self.waypoints[0, 0]:.2g} s), designed for position "
            "loops settling in " + ", ".join(f"{s:g}" for s in self.settle) + " s.",
            "It should resolve (worst over those settling times):",
        ]
        lines += self.question_lines()
        for c in self.unanswerable:
            lines.append(f"  Not answerable by a flight plan: {c['name']} ({c['reason']}).")
        lines.append("Predicted extremes:")
        lines += self.limit_lines()
        if not self.within_limits():
            lines.append("  WARNING: a predicted flight exceeds a limit; fly it with care.")
        return "\n".join(lines)

    def print(self) -> None:
        """Print :meth:`summary`."""
        print(self.summary())

    def to_dict(self) -> dict:
        """JSON-ready dictionary (``sindyjax design --json``)."""

        def clean(d):
            return {
                k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in d.items()
            }

        return {
            "waypoints": [
                dict(zip(PLAN_COLUMNS, map(float, r), strict=True)) for r in self.waypoints
            ],
            "duration": self.duration,
            "questions": [
                {
                    "kind": q.kind,
                    "text": q.text,
                    "answered": bool(
                        self.answered.get(
                            q.kind if q.kind != "inertia" else f"inertia_{'xyz'[q.axis]}"
                        )
                    ),
                }
                for q in self.questions
            ],
            "unanswerable": list(self.unanswerable),
            "predicted": {
                str(st): {k: clean(v) for k, v in s.items()} for st, s in self.predicted.items()
            },
            "first": {k: clean(v) for k, v in self.first.items()},
            "n_flights": self.n_flights,
            "random": [{k: clean(v) for k, v in r.items()} for r in self.random],
            "seen": {str(st): s for st, s in self.seen.items()},
            "limits": self.limits,
            "settle": list(self.settle),
            "within_limits": self.within_limits(),
        }

    def plot(self, path: str | os.PathLike | None = None):
        """The planned path: top view and height against time, per settling time."""
        import matplotlib.pyplot as plt

        fig, (ax_xy, ax_h) = plt.subplots(1, 2, figsize=(11, 4.2))
        for st, fl in self.flights.items():
            x = np.asarray(fl.x)
            ax_xy.plot(x[:, 1], x[:, 0], lw=1.2, label=f"predicted, settling {st:g} s")
            ax_h.plot(np.asarray(fl.t), -x[:, 2], lw=1.2, label=f"settling {st:g} s")
        wp = self.waypoints
        ax_xy.plot(wp[:, 2], wp[:, 1], "k+", ms=10, mew=2, label="waypoints")
        for i, r in enumerate(wp):
            ax_xy.annotate(str(i), (r[2], r[1]), textcoords="offset points", xytext=(4, 4))
        bx, by, zmax = self.limits["box"]
        ax_xy.add_patch(plt.Rectangle((-by, -bx), 2 * by, 2 * bx, fill=False, ls="--", color="0.5"))
        ax_xy.set(xlabel="east y (m)", ylabel="north x (m)", title="top view", aspect="equal")
        t_edges = np.append(wp[:, 0], self.duration)
        ax_h.step(
            t_edges,
            np.append(-wp[:, 3], -wp[-1, 3]),
            where="post",
            color="k",
            lw=1,
            label="waypoint height",
        )
        ax_h.axhline(3 * self.rotor_radius, color="C3", ls=":", label="3 rotor radii")
        ax_h.set(xlabel="t (s)", ylabel="height (m)", title="height", ylim=(0, zmax * 1.05))
        ax_xy.legend(fontsize=7)
        ax_h.legend(fontsize=7)
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, dpi=110)
            plt.close(fig)
        return fig
