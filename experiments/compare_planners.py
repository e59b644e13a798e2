"""Planner comparison with ompl.tools.Benchmark: several OMPL planners, each with the exact
checker alone and with the pre-filter sampler, on chosen MotionBenchMaker problems.

    python -m experiments.compare_planners --families box table_pick --ids 1-2 --runs 3 --out compare

Writes OMPL's benchmark .log files (one per problem and variant) into OUT/, the SQLite database
Planner Arena reads (OUT/benchmark.db; converted here: the 1.7.0 wheel lacks the converter
script), OUT/summary.md and OUT/summary.png. Motions are checked as planners.make_setup's mode
does (exact: OMPL's own validator); Benchmark times the search only and reports its own
'correct solution' check, not our gate.
"""
from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

import planners
from armfilter import Robot
from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.network import Prefilter
from armfilter.scenes import Scene
from armfilter.util.io import write_atomic
from armfilter.util.machine import this_machine
from experiments.ompl_log import logs_to_sqlite
from experiments.plan_benchmark import add_problem_arguments, id_list, mbm_problems
from experiments.run_statistics import time_statistics
from planners import ompl_compat as oc
from planners.config import DEFAULT_RANGE, SearchConfig

DEFAULT_PLANNERS = ["RRTConnect", "RRT", "PRM", "LazyPRM", "KPIECE1", "BKPIECE1", "LBKPIECE1", "EST", "SBL"]
"""BIT* is left out: in ompl 1.7.0 a Benchmark that ran BIT* crashes the process at exit (BIT*
vertices freed by a C++ exit handler through the Python-made state space, after Python shut
down). BIT* works with the plugin through planners.plan (tested); it is not benchmarked here."""
VARIANTS = ("exact", "prefilter")


def run_problem(family, i, scene, start, goal, args, robot, prefilter, checker, out: Path) -> list[Path]:
    import ompl.tools as ot

    if any("BIT" in name for name in args.planners):
        raise ArmfilterError("BIT*-family planners crash ompl 1.7.0's Benchmark at process exit; see DEFAULT_PLANNERS")
    logs = []
    prefilter.set_scene(scene)
    prefilter.warm_up()
    for variant in args.variants:
        setup = planners.make_setup(robot, scene, start, goal, mode=variant, prefilter=prefilter, checker=checker, search=SearchConfig(range=args.range))
        si = setup.getSpaceInformation()
        bench = ot.Benchmark(setup, f"{family}-{i:04d}-{variant}")
        algorithms = [oc.planner(name, si) for name in args.planners]
        for planner in algorithms:
            if hasattr(planner, "setRange"):
                planner.setRange(args.range)
            bench.addPlanner(planner)
        request = ot.Benchmark.Request()
        request.maxTime, request.maxMem, request.runCount = args.time, 8000.0, args.runs
        request.displayProgress, request.saveConsoleOutput = False, False
        bench.benchmark(request)
        log = out / f"{family}-{i:04d}-{variant}.log"
        tmp = out / f".{log.name}.tmp"
        bench.saveResultsToFile(str(tmp))
        tmp.replace(log)
        logs.append(log)
    return logs


def summary(database: Path) -> tuple[str, dict]:
    con = sqlite3.connect(str(database))
    rows = con.execute(
        "SELECT plannerConfigs.name, experiments.name, runs.time, runs.solved FROM runs"
        " JOIN plannerConfigs ON runs.plannerid = plannerConfigs.id JOIN experiments ON runs.experimentid = experiments.id"
    ).fetchall()
    con.close()
    table: dict = {}
    for planner, experiment, seconds, solved in rows:
        table.setdefault((planner.replace("geometric_", ""), experiment.rsplit("-", 1)[1]), []).append((seconds, solved))
    lines = ["| planner | variant | runs | solved | mean s | median s |", "|---|---|---|---|---|---|"]
    for (planner, variant), runs in sorted(table.items()):
        times = time_statistics(t for t, _ in runs)
        lines.append(f"| {planner} | {variant} | {len(runs)} | {sum(bool(s) for _, s in runs) / len(runs):.0%} | "
                     f"{times['mean_s']:.3f} | {times['median_s']:.3f} |")
    return "\n".join(lines) + "\n", table


def figure(table: dict, path: Path) -> None:
    from armfilter.figures import _pyplot, save_figure

    plt = _pyplot()
    keys = sorted(table)
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(keys)), 4))
    ax.boxplot([[t for t, _ in table[k]] for k in keys])
    ax.set_xticks(range(1, len(keys) + 1), [f"{p}\n{v}" for p, v in keys], rotation=70, fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("time per run (s)")
    save_figure(fig, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_problem_arguments(parser, ids="1-2", families=["box", "table_pick"])
    parser.add_argument("--planners", nargs="+", default=DEFAULT_PLANNERS)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--runs", type=int, default=3, help="runs per planner and problem")
    parser.add_argument("--time", type=float, default=5.0, help="seconds per run")
    parser.add_argument("--range", type=float, default=DEFAULT_RANGE)
    parser.add_argument("--out", default="compare", help="output folder")
    args = parser.parse_args(argv)
    oc.quiet()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = Robot.load("panda")
    prefilter = Prefilter.load("panda", robot=robot)
    machine = this_machine().describe(threads=prefilter.threads, precision=prefilter.PREDICT_PRECISION)
    print(machine)
    checker = ExactChecker(robot, Scene(()))
    logs = []
    for family, i, scene, start, goal, _ in mbm_problems(Path(args.problems), args.families, id_list(args.ids), robot):
        try:
            logs += run_problem(family, i, scene, start, goal, args, robot, prefilter, checker, out)
        except planners.PlanningInputError as e:
            print(f"skipping {family} {i}: {e}", file=sys.stderr)
        print(f"{family} {i} done", file=sys.stderr)
    database = out / "benchmark.db"
    database.unlink(missing_ok=True)
    runs = logs_to_sqlite(logs, database)
    table_md, table = summary(database)
    write_atomic(out / "summary.md", f"{machine}\n\n{table_md}".encode())
    figure(table, out / "summary.png")
    print(table_md)
    print(f"{runs} runs from {len(logs)} logs in {database} (open it in Planner Arena)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
