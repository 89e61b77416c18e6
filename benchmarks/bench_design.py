"""Experiment design: does one designed flight answer what the first flight left open?

World (also the tests', ``tests/_design_world.py``): the independent NumPy multirotor
(``tests/_plant.py``, rotor radius 0.06 m) hovers 10 s at 1 m with its own attitude
excitation and absolute sensor noise. ``sindyjax.discover`` on that flight leaves three
questions open: the ground effect is not testable, the named rotor drag is not separable from
a linear drag, and the mass is not identified. For each question and seed,
``sindyjax.design_experiment`` plans a 20 s flight for that question; the plan is flown by
the plant's own autopilot (a speed-limited reference filter, not sindyjax's controller) with
a settling time of 1, 2.5 or 4 s (cycled over the seeds) and ``discover`` runs on the new
flight alone. Answered means: ground effect named with ``|g_e - 1| <= 0.15`` when a
Cheeseman-Bennett ground effect is hidden, and not named when none is (the null flight of the
same plan); rotor drag named and not reported inseparable from a linear drag; mass identified
by discover's rule and within 3% of 0.5 kg. The same is scored for a random plan of the same
length, waypoint count, box and clearance, and for a longer flight of the first kind (20 s
more hover). Predicted and achieved statistics are recorded side by side.

Run: ``python benchmarks/bench_design.py [--seeds 10]`` (writes design.json).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import sindyjax as sj  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
import _design_world as world  # noqa: E402
from _machine import write_result  # noqa: E402

SETTLES = (1.0, 2.5, 4.0)
DURATION = 20.0


def _answered(kind: str, report: dict, null: dict | None = None) -> bool:
    if kind == "ground_effect":
        named, ge = world.ground_reading(report)
        clean = null is None or not world.ground_reading(null)[0]
        return bool(named and ge is not None and abs(ge - 1.0) <= 0.15 and clean)
    if kind == "separate":
        return world.separated(report)
    return world.mass_identified(report)


def _achieved(kind: str, report: dict) -> dict:
    if kind == "ground_effect":
        named, ge = world.ground_reading(report)
        rec = report["physical"]["effects"].get("ground_effect", {}).get("g_e", {})
        return {"named": named, "g_e": ge, "g_e_std": rec.get("std")}
    if kind == "separate":
        ps = [i.get("p") for i in report["identifiability"] if "effects" in i]
        return {"separated": world.separated(report), "inseparable_p": ps}
    m = report["physical"]["mass"]
    return {
        "mass": m["value"],
        "relative_std": m["std"] / m["value"],
        "identified": m["identified"],
    }


def _discover(f):
    return sj.discover(f, rotor_radius=world.RADIUS).to_dict()


def _score(kind, seed, waypoints, settle):
    ge = 1.0 if kind == "ground_effect" else 0.0
    f = world.fly_plan(seed, waypoints, DURATION, settle, ground_effect=ge, rotor_radius=0.06)
    rep = _discover(f)
    null = None
    if kind == "ground_effect":
        f0 = world.fly_plan(seed, waypoints, DURATION, settle, rotor_radius=0.06)
        null = _discover(f0)
    return (
        _answered(kind, rep, null),
        _achieved(kind, rep),
        null is not None and (world.ground_reading(null)[0]),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    t0 = time.time()
    rows = []
    for seed in range(args.seeds):
        settle = SETTLES[seed % len(SETTLES)]
        first = world.first_flight(seed)
        report = sj.discover(first, rotor_radius=world.RADIUS)
        open_kinds = sorted({q.kind for q in sj.quadcopter.discovery.open_questions(report)[0]})
        # The simple alternative: a longer flight of the same kind (20 s of the same hover).
        longer = world.flight(seed + 500, n=4001, plan=world.HOVER, thrust_excitation=0.0)
        rep_long = _discover(longer)
        for kind in ("ground_effect", "separate", "mass"):
            rec = {"seed": seed, "question": kind, "settle": settle, "open": kind in open_kinds}
            if kind not in open_kinds:
                rows.append(rec)
                continue
            kw = {"min_height": 0.06} if kind == "ground_effect" else {}
            t1 = time.time()
            plan = sj.design_experiment(
                first, report, questions=(kind,), key=jax.random.PRNGKey(seed), **kw
            )
            rec["design_s"] = time.time() - t1
            rec["predicted"] = plan.to_dict()["predicted"]
            rec["predicted_answered"] = bool(plan.answered[kind])
            rec["within_limits"] = plan.within_limits()
            ok, ach, null_named = _score(kind, seed, plan.waypoints, settle)
            rec.update(designed=ok, achieved=ach, null_named=bool(null_named))
            rnd = world.random_plan(seed, len(plan.waypoints), DURATION, zmin=0.06)
            ok_r, ach_r, null_r = _score(kind, seed, rnd, settle)
            rec.update(random=ok_r, random_achieved=ach_r, random_null_named=bool(null_r))
            rec["longer"] = _answered(kind, rep_long) if kind != "ground_effect" else False
            rows.append(rec)
            print(
                f"seed {seed} {kind:14s} settle {settle:g}: designed {ok} (predicted "
                f"{rec['predicted_answered']}), random {ok_r}, longer hover {rec['longer']}",
                flush=True,
            )
    summary = {}
    for kind in ("ground_effect", "separate", "mass"):
        rs = [r for r in rows if r["question"] == kind and r["open"]]
        summary[kind] = {
            "open": len(rs),
            "designed": sum(r["designed"] for r in rs),
            "random": sum(r["random"] for r in rs),
            "longer_hover": sum(r["longer"] for r in rs),
            "predicted_answered": sum(r["predicted_answered"] for r in rs),
            "within_limits": sum(r["within_limits"] for r in rs),
            "null_named": sum(r.get("null_named", False) for r in rs),
        }
    print(summary)
    out = write_result(
        "design",
        {
            "command": f"python benchmarks/bench_design.py --seeds {args.seeds}",
            "seconds": time.time() - t0,
            "summary": summary,
            "rows": rows,
        },
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
