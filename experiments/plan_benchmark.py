"""End-to-end planning time: plain OMPL RRT-Connect with the exact checker against the pre-filter
modes, side by side on the same problems and seeds, every returned path re-validated densely.

    python -m experiments.plan_benchmark --families box table_pick --ids 1-5 --seeds 2 --out bench

Before a problem's runs the pre-filter's voxel grid for its scene is filled once
(Prefilter.warm_up); that time is reported as scene_setup_s, not as planning time: it is paid
once per scene, however many queries follow. The end-to-end time of a run is that of one query
in a new scene, from its files to a certified path: reading them, switching the checker to the
scene, the warm-up (network modes) and planning. Problems: MoveIt scene/request YAML pairs under --problems (default ../shared/mbm/panda when
present), else --random N problems in random paper scenes. Writes OUT.json, OUT.md and OUT.png;
each problem's runs go to OUT.runs.jsonl as they finish, and --resume carries on from there.
--split N reports problems 1-N (where constants were chosen) and those above N apart.
An invalid path from any armfilter mode is reported and makes the exit status 1; the plain-OMPL
baseline at OMPL's default resolution ("exact-default") is reported with its invalid-path rate.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

import planners
from armfilter import Robot
from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.exact.paths import max_penetration
from armfilter.network import Prefilter
from armfilter.scenes import Scene, read_request, read_scene
from armfilter.util.io import write_atomic, write_json
from armfilter.util.machine import this_machine
from armfilter.util.progress import progress
from experiments.run_statistics import time_statistics
from planners.config import DEFAULT_RANGE, SamplerConfig, SearchConfig

DEFAULT_PROBLEMS = Path(os.environ.get("ARMFILTER_MBM", Path(__file__).resolve().parents[1].parent / "shared" / "mbm" /
                                        "panda"))
DEFAULT_MODES = ["exact-default", "exact", "prefilter", "lazy", "lazy+prefilter"]
BASELINE = "exact"
REPORT_STEP = 0.001
"""Radians per joint between the states at which every returned path is re-checked with depths
(ten times finer than the gate's discrete step; not timed)."""


def id_list(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def add_problem_arguments(parser, ids: str, families: list[str] | None = None) -> None:
    """--problems, --families and --ids, as every benchmark over MotionBenchMaker problems takes them."""
    parser.add_argument("--problems", default=str(DEFAULT_PROBLEMS), help="a folder of MoveIt scene/request YAML")
    parser.add_argument("--families", nargs="*", default=families)
    parser.add_argument("--ids", default=ids, help="problem numbers, e.g. 1-5,9")


class Problem(NamedTuple):
    family: str
    number: int
    scene: Scene
    start: np.ndarray
    goal: np.ndarray
    read_s: float = 0.0
    """Seconds to read its MoveIt scene and request files (0 for a generated problem)."""


def mbm_problems(root: Path, families: list[str] | None, ids: list[int], robot: Robot):
    """The MotionBenchMaker problems under root (family folders of sceneNNNN.yaml and requestNNNN.yaml)."""
    for fam in sorted(p.name for p in root.iterdir() if p.is_dir()):
        if families and fam not in families:
            continue
        for i in ids:
            scene_path = root / fam / f"scene{i:04d}.yaml"
            if scene_path.is_file():
                start = time.perf_counter()
                scene = read_scene(scene_path)
                request = read_request(root / fam / f"request{i:04d}.yaml", robot.joint_names)
                yield Problem(fam, i, scene, request.start, request.goal, time.perf_counter() - start)


def random_problems(robot: Robot, n: int, seed: int):
    """Problems in random paper scenes: a valid start and goal drawn uniformly, far apart."""
    for i in range(n):
        scene = Scene.random(seed + i)
        with ExactChecker(robot, scene) as checker:
            q = robot.sample(512, np.random.default_rng([seed, i]))
            q = q[checker.is_valid(q)]
        if len(q) < 2:
            continue
        far = int(np.argmax(np.linalg.norm(q - q[0], axis=1)))
        yield Problem("random", i, scene, q[0], q[far])


def bootstrap_ratio(base: list[float], other: list[float], stat, rng, n: int = 2000) -> tuple[float, float]:
    """95% interval of stat(base) / stat(other) over paired resamples."""
    base, other = np.asarray(base), np.asarray(other)
    idx = rng.integers(0, len(base), size=(n, len(base)))
    ratios = [stat(base[i]) / max(stat(other[i]), 1e-12) for i in idx]
    return float(np.percentile(ratios, 2.5)), float(np.percentile(ratios, 97.5))


def summarize(runs: list[dict], modes: list[str]) -> dict:
    rng = np.random.default_rng(0)
    out = {}
    for family in sorted({r["family"] for r in runs}) + ["all"]:
        rows = [r for r in runs if family in ("all", r["family"])]
        keys = sorted({(r["family"], r["problem"], r["seed"]) for r in rows})
        table = {}
        by = {(r["family"], r["problem"], r["seed"], r["mode"]): r for r in rows}
        for mode in modes:
            mine = [by[k + (mode,)] for k in keys if k + (mode,) in by]
            times = [r["seconds"] for r in mine]
            solved = [r for r in mine if r["solved"]]
            entry = {
                **time_statistics(times), "success_rate": len(solved) / max(len(mine), 1),
                "invalid_paths": sum(1 for r in solved if not r["dense_valid"]),
                "mean_exact_checks": statistics.fmean(r["exact_checks"] for r in mine),
                "mean_network_s": statistics.fmean(r["network_seconds"] for r in mine),
                "median_end_to_end_s": statistics.median(r["end_to_end_s"] for r in mine),
                "median_scene_setup_s": statistics.median(r["scene_setup_s"] for r in mine),
            }
            base = [by[k + (BASELINE,)]["seconds"] for k in keys if k + (mode,) in by and k + (BASELINE,) in by]
            if base and mode != BASELINE:
                entry["speedup_mean"] = statistics.fmean(base) / entry["mean_s"]
                entry["speedup_median"] = statistics.median(base) / entry["median_s"]
                entry["speedup_mean_ci95"] = bootstrap_ratio(base, times, np.mean, rng)
                entry["speedup_median_ci95"] = bootstrap_ratio(base, times, np.median, rng)
            table[mode] = entry
        out[family] = table
    return out


def search_summary(runs: list[dict], modes: list[str]) -> dict:
    """Per family and mode, the search of the solved runs: motions, samples, states and tree size
    (mean and median), where the time went (mean seconds), and the motions against the baseline
    mode's on the same runs (`exact`: uniform samples, the same exact checks)."""
    out = {}
    for family in sorted({r["family"] for r in runs}) + ["all"]:
        rows = [r for r in runs if family in ("all", r["family"]) and r["solved"]]
        by = {(r["family"], r["problem"], r["seed"], r["mode"]): r for r in rows}
        table = {}
        for mode in modes:
            mine = [r for r in rows if r["mode"] == mode]
            if not mine:
                continue
            entry = {"solved_runs": len(mine)}
            for key in ("motions", "samples", "states", "paths_cut", "tree_vertices", "predictions"):
                values = [r["search"][key] for r in mine if r["search"][key] is not None]  # no tree size for BIT*
                entry[key] = {"mean": statistics.fmean(values), "median": statistics.median(values)} if values else None
            entry["seconds"] = {k: statistics.fmean(r["search"]["seconds"][k] for r in mine)
                                for k in mine[0]["search"]["seconds"]}
            pairs = [(by[k[:3] + (BASELINE,)]["search"]["motions"], r["search"]["motions"])
                     for r in mine for k in [(r["family"], r["problem"], r["seed"], mode)] if k[:3] + (BASELINE,) in by]
            if pairs and mode != BASELINE:
                entry["motions_vs_baseline_mean"] = statistics.fmean(m for _, m in pairs) / statistics.fmean(b for b, _ in pairs)
            table[mode] = entry
        out[family] = table
    return out


def search_markdown(summary: dict, modes: list[str]) -> str:
    lines = [f"| family | mode | solved runs | motions checked (mean / median) | vs {BASELINE} | samples | tree | "
             "mean s: setup / motions / states / samples / OMPL / gate (of which predictions) |", "|" + "---|" * 8]
    for family, table in summary.items():
        for mode in modes:
            e = table.get(mode)
            if not e:
                continue
            t = e["seconds"]
            ratio = f"{e['motions_vs_baseline_mean']:.2f}x" if "motions_vs_baseline_mean" in e else ""
            lines.append(f"| {family} | {mode} | {e['solved_runs']} | {e['motions']['mean']:.0f} / "
                         f"{e['motions']['median']:.0f} | {ratio} | {e['samples']['mean']:.0f} | "
                         f"{e['tree_vertices']['mean'] if e['tree_vertices'] else float('nan'):.0f} | {t['setup']:.4f} / "
                         f"{t['motions']:.3f} / {t['states']:.3f} / {t['samples']:.3f} / "
                         f"{t['ompl']:.3f} / {t['gate']:.3f} ({t['predictions']:.3f}) |")
    return "\n".join(lines) + "\n"


def markdown(summary: dict, modes: list[str]) -> str:
    lines = ["| family | mode | solved | invalid | median s | mean s | p95 s | end-to-end median s | exact checks | "
             "network s | speed-up (mean, 95% CI) | speed-up (median, 95% CI) |", "|" + "---|" * 12]
    for family, table in summary.items():
        for mode in modes:
            e = table.get(mode)
            if not e:
                continue
            su = (f"{e['speedup_mean']:.2f} ({e['speedup_mean_ci95'][0]:.2f}-{e['speedup_mean_ci95'][1]:.2f})"
                  if "speedup_mean" in e else "baseline" if mode == BASELINE else "")
            sm = (f"{e['speedup_median']:.2f} ({e['speedup_median_ci95'][0]:.2f}-{e['speedup_median_ci95'][1]:.2f})"
                  if "speedup_median" in e else "")
            lines.append(f"| {family} | {mode} | {e['success_rate']:.0%} | {e['invalid_paths']} | {e['median_s']:.3f} | "
                         f"{e['mean_s']:.3f} | {e['p95_s']:.3f} | {e['median_end_to_end_s']:.3f} | "
                         f"{e['mean_exact_checks']:.0f} | {e['mean_network_s']:.3f} "
                         f"| {su} | {sm} |")
    return "\n".join(lines) + "\n"


def figure(runs: list[dict], modes: list[str], path: str) -> None:
    from armfilter.figures import _pyplot, save_figure

    plt = _pyplot()
    families = sorted({r["family"] for r in runs})
    fig, axes = plt.subplots(1, len(families), figsize=(3.2 * len(families), 4), squeeze=False)
    for ax, fam in zip(axes[0], families):
        data = [[r["seconds"] for r in runs if r["family"] == fam and r["mode"] == m] for m in modes]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(modes) + 1), modes, rotation=60, fontsize=7)
        ax.set_yscale("log")
        ax.set_title(fam)
    axes[0][0].set_ylabel("planning time (s)")
    save_figure(fig, path)


RAW, SIMPLIFIER = "exact-raw", "exact+simplifier"
"""The shortening's baselines: the exact mode's raw certified path (plan(shorten=False)) and OMPL's
simplifier on it (plan(simplify=True), the gate after it)."""


def variants(args) -> list[tuple[str, str, SearchConfig, dict]]:
    """(label, mode, search config for seed 0, plan's other options) of each run per problem and
    seed: the modes asked for (plan's defaults: paths shortened, except exact-default's), with
    --shortening compare (the default, where "exact" runs) the exact mode's raw path and OMPL's
    simplifier on the same problems and seeds, with --exact-step an exact mode whose search
    checks motions every STEP rad per joint, and with --exact-batch the exact mode with OMPL's
    own RRTConnect and compiled batch motion checks (the search before the compiled one)."""
    common = dict(planner=args.planner, range=args.range, guarantee=args.guarantee)
    out = [(m, m, SearchConfig(**common, sampler=args.sampler_config if planners.MODES[m].sampler else SamplerConfig()),
            {}) for m in args.modes]
    if args.shortening == "compare" and "exact" in args.modes:
        out.append((RAW, "exact", SearchConfig(**common), {"shorten": False}))
        out.append((SIMPLIFIER, "exact", SearchConfig(**common), {"simplify": True}))
    if args.exact_step:
        out.append((f"exact-step{args.exact_step:g}", "exact",
                    SearchConfig(**common, search_check="step", max_step=args.exact_step), {}))
    if args.exact_batch:
        out.append(("exact-batch", "exact", SearchConfig(**common, search_check="batch"), {}))
    return out


def shortening_summary(runs: list[dict]) -> dict | None:
    """The exact mode's shortened paths against its raw ones and OMPL's simplifier's, on the same
    problems and seeds: times (median, mean, p95), the ratio of the median times to the raw
    plan's, path lengths (median, and the median of the per-run ratios), trajectory durations."""
    by = {(r["family"], r["problem"], r["seed"], r["mode"]): r for r in runs}
    keys = sorted({k[:3] for k in by if k[3] == "exact"})
    keys = [k for k in keys if all(k + (m,) in by for m in ("exact", RAW, SIMPLIFIER))]
    if not keys:
        return None
    out = {"runs": len(keys)}
    for mode in ("exact", RAW, SIMPLIFIER):
        mine = [by[k + (mode,)] for k in keys]
        solved = [r for r in mine if r["solved"]]
        out[mode] = {**time_statistics([r["seconds"] for r in mine]), "solved": len(solved),
                     "invalid": sum(1 for r in solved if not r["dense_valid"]),
                     "median_length": statistics.median(r["path_length"] for r in solved) if solved else None,
                     "median_waypoints": statistics.median(r["waypoints"] for r in solved) if solved else None,
                     "median_trajectory_s": statistics.median(r["trajectory_s"] for r in solved) if solved else None}
    both = [k for k in keys if all(by[k + (m,)]["solved"] for m in ("exact", RAW, SIMPLIFIER))]
    for mode in ("exact", SIMPLIFIER):
        out[mode]["median_time_vs_raw"] = out[mode]["median_s"] / out[RAW]["median_s"]
        out[mode]["median_length_ratio_vs_raw"] = statistics.median(
            by[k + (mode,)]["path_length"] / max(by[k + (RAW,)]["path_length"], 1e-12) for k in both)
    out["exact"]["median_length_ratio_vs_simplifier"] = statistics.median(
        by[k + ("exact",)]["path_length"] / max(by[k + (SIMPLIFIER,)]["path_length"], 1e-12) for k in both)
    out["exact"]["shorter_or_equal_share"] = statistics.fmean(
        by[k + ("exact",)]["path_length"] <= by[k + (SIMPLIFIER,)]["path_length"] + 1e-9 for k in both)
    out["exact"]["median_shorten_s"] = statistics.median(by[k + ("exact",)]["shorten_s"] for k in keys)
    return out


def shortening_markdown(summary: dict | None) -> str:
    if not summary:
        return ""
    lines = [f"Shortening ({summary['runs']} runs): | path | solved | invalid | median s | mean s | p95 s | "
             "median s / raw's | median length (rad) | waypoints | trajectory s |", "|" + "---|" * 9]
    for mode, label in (("exact", "exact, shortened (default)"), (RAW, "exact, raw"),
                        (SIMPLIFIER, "exact + OMPL's simplifier")):
        e = summary[mode]
        ratio = f"{e['median_time_vs_raw']:.2f}" if "median_time_vs_raw" in e else "1"
        lines.append(f"| {label} | {e['solved']} | {e['invalid']} | {e['median_s'] * 1e3:.2f} ms | "
                     f"{e['mean_s'] * 1e3:.2f} ms | {e['p95_s'] * 1e3:.2f} ms | {ratio} | {e['median_length']:.3f} | "
                     f"{e['median_waypoints']:.0f} | {e['median_trajectory_s']:.2f} |")
    e = summary["exact"]
    lines.append(f"\nShortened / simplifier's length, median per run: {e['median_length_ratio_vs_simplifier']:.3f} "
                 f"(as short or shorter in {e['shorter_or_equal_share']:.0%} of runs); shortening's own median "
                 f"{e['median_shorten_s'] * 1e3:.2f} ms.")
    return "\n".join(lines) + "\n"


def run_problem(problem: Problem, args, robot, prefilter, checker) -> list[dict]:
    """Every seed and mode on one problem, modes interleaved so they share the machine's state.
    Each run records, beside its planning time, what a query in this new scene costs from its
    files: reading them, switching the checker to the scene, the network's warm-up (network
    modes), and planning (end_to_end_s)."""
    family, i, scene, start, goal, read_seconds = problem
    runs = []
    started = time.perf_counter()
    checker.scene = scene
    switch_seconds = time.perf_counter() - started
    setup_seconds = 0.0
    if any(planners.MODES[mode].network for _, mode, _, _ in variants(args)):
        prefilter.set_scene(scene)
        setup_seconds = prefilter.warm_up()  # the scene's voxel grid, once per scene, reported apart
    for seed in range(args.seeds):
        for label, mode, search, options in variants(args):
            checker.forget()  # each run pays for its own gate
            r = planners.plan(robot, scene, start, goal, mode=mode, search=replace(search, seed=seed),
                              timeout=args.timeout, prefilter=prefilter, checker=checker, **options)
            # A path is valid when it is certified (continuous) and, independently of the gate, no
            # state at REPORT_STEP along it penetrates (depths: a finer, separate check).
            depth = max_penetration(checker, r.path, REPORT_STEP) if r.solved else None
            valid = bool(r.dense_check.valid and depth <= 0) if r.solved else None
            runs.append({"family": family, "problem": i, "seed": seed, "mode": label, "solved": r.solved,
                         "seconds": r.planning_seconds, "exact_checks": r.exact_checks,
                         "network_states": r.network_states, "network_seconds": r.network_seconds,
                         "pruned": r.pruned, "path_length": r.path_length, "dense_valid": valid,
                         "raw_length": r.raw_length, "shorten_s": r.shorten_seconds,
                         "waypoints": len(r.path) if r.solved else None,
                         "trajectory_s": r.trajectory.duration if r.trajectory is not None else None,
                         "timing_s": r.timing_seconds,
                         "network_choice": r.network_choice, "network_costs": r.network_costs,
                         "repaired_segments": r.repaired_segments, "scene_setup_s": setup_seconds,
                         "scene_read_s": read_seconds, "checker_scene_s": switch_seconds,
                         "end_to_end_s": read_seconds + switch_seconds + r.planning_seconds
                         + (setup_seconds if planners.MODES[mode].network else 0.0),
                         "gate_states": r.dense_check.states_checked if r.solved else None,
                         "certified": bool(r.dense_check.valid) if r.solved else None,
                         "max_depth_mm": depth * 1000 if r.solved else None,
                         "search": asdict(r.search)})
            if valid is False:
                print(f"\nINVALID PATH: {family} {i} seed {seed} mode {label}: continuous check "
                      f"{'passed' if r.dense_check.valid else 'failed'}, deepest state at {REPORT_STEP} rad "
                      f"{depth * 1000:.2f} mm", file=sys.stderr)
    return runs


class Journal:
    """OUT.runs.jsonl: a header line with the arguments the runs were made with, then one line
    per finished problem; --resume reads it back and skips those problems (a line cut off by a
    stop is dropped and its problem run again). A journal made with other arguments is refused,
    naming them."""

    def __init__(self, path: Path, arguments: dict, resume: bool):
        self.path, self.done = path, {}
        if resume and path.is_file():
            lines = path.read_text().splitlines()
            header = json.loads(lines[0]) if lines else {}
            differ = sorted(k for k in set(header) | set(arguments) if header.get(k) != arguments.get(k))
            if differ:
                said = ", ".join(f"{k}: {header.get(k)!r} there, {arguments.get(k)!r} here" for k in differ)
                raise SystemExit(f"{path}: made with other arguments ({said}); drop --resume to start afresh")
            for line in lines[1:]:
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue
                self.done[(entry["family"], entry["problem"])] = entry["runs"]
            path.write_text("".join(json.dumps(v) + "\n" for v in [header] + [
                {"family": f, "problem": i, "runs": runs} for (f, i), runs in self.done.items()]))
        else:
            path.write_text(json.dumps(arguments) + "\n")

    def add(self, family: str, problem: int, runs: list[dict]) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps({"family": family, "problem": problem, "runs": runs}) + "\n")


def portable(path: str) -> str:
    """`path` relative to the repository where it lies beside or below it (the shared problems:
    ../shared/mbm/panda), else its name: results files name no machine's folders."""
    import os

    relative = os.path.relpath(Path(path).resolve(), Path(__file__).resolve().parents[1])
    return relative if relative.count("..") <= 1 else Path(path).name


def replace_seeds(args, seeds: int) -> argparse.Namespace:
    return argparse.Namespace(**{**vars(args), "seeds": seeds})


def option_value(text: str):
    """A KEY=VALUE option's value: an int, a float, or the text itself (a strategy's name)."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_problem_arguments(parser, ids="1-5")
    parser.add_argument("--random", type=int, metavar="N",
                        help="plan N random problems instead of MotionBenchMaker's (--problems, --ids ignored)")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--modes", nargs="+", default=DEFAULT_MODES, choices=sorted(planners.MODES))
    parser.add_argument("--exact-step", type=float, metavar="STEP",
                        help="also run the exact mode with motions checked every STEP rad per joint in the search")
    parser.add_argument("--exact-batch", action="store_true",
                        help="also run the exact mode with OMPL's RRTConnect and compiled batch motion checks")
    parser.add_argument("--shortening", choices=["compare", "off"], default="compare",
                        help="compare: also run the exact mode's raw path (exact-raw) and OMPL's simplifier "
                             "(exact+simplifier) on the same problems and seeds")
    parser.add_argument("--planner", default="RRTConnect")
    parser.add_argument("--timeout", type=float, default=30.0)
    parser.add_argument("--range", type=float, default=DEFAULT_RANGE)
    parser.add_argument("--guarantee", choices=["continuous", "discrete"], default="continuous",
                        help="what the safe modes certify (armfilter.exact.paths.GUARANTEES)")
    parser.add_argument("--model", default="panda")
    parser.add_argument("--threshold", type=float,
                        help="metres: the depth above which the network modes take a state as colliding "
                             "(default: the model's threshold)")
    parser.add_argument("--sampler", nargs="*", default=[], metavar="KEY=VALUE",
                        help="PrefilterSampler options, e.g. batch=256 keep=16 segment_points=4")
    parser.add_argument("--split", type=int, metavar="N",
                        help="also report problems 1-N and those above N apart (constants chosen on 1-N)")
    parser.add_argument("--out", default="results/plan-bench",
                        help="output path without extension: OUT.json, OUT.md, OUT.png and the journal OUT.runs.jsonl")
    parser.add_argument("--resume", action="store_true", help="skip the problems OUT.runs.jsonl already holds")
    args = parser.parse_args(argv)
    if not args.out:
        parser.error("--out must name the results' path (without extension)")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if args.split is not None and args.split < 1:
        parser.error(f"--split must be a problem number >= 1, got {args.split}")
    if args.exact_step is not None and not args.exact_step > 0:
        parser.error(f"--exact-step must be a positive number of radians, got {args.exact_step}")
    try:
        args.sampler_config = SamplerConfig(**{k: option_value(v) for k, v in (o.split("=", 1) for o in args.sampler)})
    except (TypeError, ValueError, ArmfilterError) as e:
        parser.error(f"--sampler: {e}")

    robot = Robot.load("panda")
    prefilter = Prefilter.load(args.model, robot=robot)
    if args.threshold is not None:
        prefilter.threshold = args.threshold
    machine = this_machine().describe(threads=prefilter.threads, precision=prefilter.PREDICT_PRECISION)
    print(machine)
    print(f"model {args.model}, threshold {prefilter.threshold:g} m")
    root = Path(args.problems)
    if args.random is None and not root.is_dir():
        parser.error(f"--problems {root}: no such folder of MotionBenchMaker problems (set it, or $ARMFILTER_MBM; "
                     f"--random N plans random problems instead)")
    if args.random is not None and args.random < 1:
        parser.error(f"--random must be >= 1, got {args.random}")
    problems = list(mbm_problems(root, args.families, id_list(args.ids), robot) if args.random is None
                    else random_problems(robot, args.random, 0))
    checker = ExactChecker(robot, Scene(()))
    arguments = {k: v for k, v in vars(args).items() if k not in ("sampler_config", "resume", "split")}
    journal = Journal(Path(args.out + ".runs.jsonl"), arguments, args.resume)
    todo = [p for p in problems if p[:2] not in journal.done]
    if todo:  # one untimed round first: the compiled checks and predictions load on their first calls
        try:
            run_problem(todo[0], replace_seeds(args, 1), robot, prefilter, checker)
        except planners.PlanningInputError:
            pass
    runs, refused = [], []
    for n, problem in enumerate(problems):
        family, i = problem.family, problem.number
        if (family, i) in journal.done:
            runs += journal.done[family, i]
            continue
        try:
            mine = run_problem(problem, args, robot, prefilter, checker)
        except planners.PlanningInputError as e:  # a start or goal past Franka's limits, or in collision
            print(f"\nrefused {family} {i}: {e}", file=sys.stderr)
            refused.append({"family": family, "problem": i, "reason": str(e)})
            mine = []
        runs += mine
        journal.add(family, i, mine)
        progress(f"problem {n + 1}/{len(problems)}")
    print(file=sys.stderr)
    named = ", ".join(f"{r['family']} {r['problem']}" for r in refused) or "none"
    if refused:
        print(f"{len(refused)} problems refused: {named}", file=sys.stderr)
    failures = sum(1 for r in runs if r["dense_valid"] is False and r["mode"] != "exact-default")
    configs = {label: {"mode": mode, "search": search.to_dict(), "options": options}
               for label, mode, search, options in variants(args)}
    labels = list(configs)
    if not runs:
        print("no problem could be planned", file=sys.stderr)
        return 1
    parts = {"all problems": runs}
    if args.split is not None:
        parts[f"problems 1-{args.split}"] = [r for r in runs if r["problem"] <= args.split]
        parts[f"problems above {args.split}"] = [r for r in runs if r["problem"] > args.split]
    summaries = {name: (summarize(part, labels), search_summary(part, labels)) for name, part in parts.items() if part}
    shortening = {name: shortening_summary(part) for name, part in parts.items() if part}
    table = f"{len(refused)} of {len(problems)} problems refused as input ({named})\n\n" + "\n".join(
        f"### {name}\n\n{markdown(summary, labels)}\n{search_markdown(search, labels)}\n"
        f"{shortening_markdown(shortening[name])}" for name, (summary, search) in summaries.items())
    print(table)
    summary, search = summaries["all problems"]
    write_json(args.out + ".json", {"args": {**arguments, "split": args.split, "problems": portable(args.problems),
                                             "out": Path(args.out).name}, "configs": configs,
                                    "machine": machine, "summary": summary, "search": search,
                                    "shortening": shortening, "refused": refused,
                                    "parts": {k: {"summary": a, "search": b} for k, (a, b) in summaries.items()},
                                    "runs": runs})
    write_atomic(args.out + ".md", table.encode())
    figure(runs, labels, args.out + ".png")
    if failures:
        print(f"{failures} invalid paths from armfilter modes", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
