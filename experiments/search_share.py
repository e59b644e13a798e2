"""Where the safe `exact` mode's planning time goes, and the most any network mode could save.

    python -m experiments.search_share --ids 1-10 --seeds 3 --out share

Each run is `plan(mode="exact", search_check="batch")` taken apart by its SearchStats: the
setup, the search (OMPL's RRT-Connect with the exact state and motion checks, each call timed;
the default compiled search has no callbacks to take apart), then the exact gate with its
repairs. A network
that answered every search check for free, and always right, would leave the same tree, the
same path and the same gate, so a run's time could fall at most to its time minus its search
checks; the ratio of the two is the bound printed per family (median, mean and p95 taken over
runs, as plan_benchmark takes them). The bound is generous: even a free network's answers
reach OMPL through a Python callback, which is counted here as saved.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

import planners
from armfilter import Robot
from armfilter.exact import ExactChecker
from armfilter.util.io import write_json
from armfilter.util.machine import this_machine
from armfilter.util.progress import progress
from experiments.plan_benchmark import add_problem_arguments, id_list, mbm_problems
from planners import plan
from planners.config import SearchConfig


def run(robot, scene, start, goal, checker, seed: int, timeout: float) -> dict:
    """One exact-mode plan, its time split into search checks (state and motion checks, from
    PlanResult.search), gate and the rest."""
    checker.forget()
    r = plan(robot, scene, start, goal, mode="exact", search=SearchConfig(seed=seed, search_check="batch"),
             timeout=timeout, checker=checker, shorten=False, timing=None)  # the search and the gate, raw
    t = r.search.seconds
    checks_s = t["motions"] + t["states"]
    return {"solved": r.solved, "seconds": r.planning_seconds, "gate_s": t["gate"], "search_checks_s": checks_s,
            "search_checks": r.search.motions + r.search.states, "rest_s": t["setup"] + t["search"] - checks_s,
            "exact_checks": r.exact_checks}


def summarize(runs: list[dict]) -> dict:
    out = {}
    for family in sorted({r["family"] for r in runs}) + ["all"]:
        rows = [r for r in runs if family in ("all", r["family"])]
        t = np.array([r["seconds"] for r in rows])
        floor = t - np.array([r["search_checks_s"] for r in rows])
        out[family] = {
            "runs": len(rows), "solved": sum(r["solved"] for r in rows),
            **{f"median_{k}": statistics.median(r[k] for r in rows)
               for k in ("seconds", "gate_s", "search_checks_s", "rest_s", "search_checks")},
            "share_search_checks": float(sum(r["search_checks_s"] for r in rows) / t.sum()),
            "bound_median": float(np.median(t) / np.median(floor)), "bound_mean": float(t.mean() / floor.mean()),
            "bound_p95": float(np.percentile(t, 95) / np.percentile(floor, 95)),
        }
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_problem_arguments(parser, ids="1-10")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=30.0)
    parser.add_argument("--out", help="output path without extension (writes OUT.json)")
    args = parser.parse_args(argv)
    root = Path(args.problems)
    if not root.is_dir():
        raise SystemExit(f"--problems {root}: not a folder of MoveIt scene/request YAML")
    machine = this_machine().describe(threads=1)
    print(machine)
    robot = Robot.load("panda")
    problems = list(mbm_problems(root, args.families, id_list(args.ids), robot))
    checker = ExactChecker(robot, problems[0][2]) if problems else None
    runs = []
    for n, (family, i, scene, start, goal, _) in enumerate(problems):
        checker.scene = scene
        for seed in range(args.seeds):
            try:
                runs.append({"family": family, "problem": i, "seed": seed,
                             **run(robot, scene, start, goal, checker, seed, args.timeout)})
            except planners.PlanningInputError as e:
                print(f"\nskipping {family} {i}: {e}", file=sys.stderr)
                break
        progress(f"problem {n + 1}/{len(problems)}")
    print(file=sys.stderr)
    summary = summarize(runs)
    print("| family | runs | median ms | gate ms | search checks ms | rest ms | checks | share of checks | "
          "bound median | bound mean | bound p95 |\n" + "|---" * 11 + "|")
    for family, e in summary.items():
        print(f"| {family} | {e['runs']} | {e['median_seconds'] * 1e3:.1f} | {e['median_gate_s'] * 1e3:.1f} | "
              f"{e['median_search_checks_s'] * 1e3:.1f} | {e['median_rest_s'] * 1e3:.1f} | {e['median_search_checks']:.0f} | "
              f"{e['share_search_checks']:.0%} | {e['bound_median']:.2f}x | {e['bound_mean']:.2f}x | {e['bound_p95']:.2f}x |")
    if args.out:
        write_json(args.out + ".json", {"args": vars(args), "machine": machine, "summary": summary, "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
