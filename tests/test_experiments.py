"""Each benchmark script end to end on a tiny configuration, and its summary statistics."""
import json

import numpy as np
import pytest
from conftest import mbm_dir

from experiments import (
    checker_speed,
    exact_primitives,
    network_speed,
    patch_coverage,
    plan_benchmark,
    prediction_speed,
    search_share,
    ship_model,
)
from planners.config import SearchConfig


def test_checker_speed_tiny(tmp_path):
    out = tmp_path / "speed"
    assert checker_speed.main(["--batch", "64", "--repeats", "1", "--out", str(out)]) == 0
    result = json.loads((tmp_path / "speed.json").read_text())["results"][0]
    for row in checker_speed.NAMES:
        assert result[row]["total_ms"] > 0 and result[row]["percent_of_exact"] > 0
    assert result["probes_cold"]["median"] > 0
    assert "Voxel grids generation" in (tmp_path / "speed.md").read_text()


def test_exact_primitives_tiny(tmp_path):
    out = tmp_path / "prim"
    code = exact_primitives.main(["--problems", str(tmp_path / "none"), "--ids", "3", "--states", "200",
                                  "--motions", "40", "--out", str(out)])
    assert code == 0
    data = json.loads((tmp_path / "prim.json").read_text())
    summary = data["summary"]
    assert 0 < summary["colliding states"] < 1 and summary["state_is_valid free"] > 0
    assert summary["certify_motion free (per motion)"] > 0 and "CPU" in data["machine"]
    assert "certify_motion colliding" in (tmp_path / "prim.md").read_text()


def test_patch_coverage_against_the_feature_vectors_origins(any_robot, tmp_path):
    """Distances beyond each patch, recomputed from the patch origins the network is given and
    the bodies' poses as quaternions; the reference point itself is always deep inside."""
    from armfilter.network import FeatureBuilder, VoxelGrid
    from armfilter.scenes import Scene

    builder = FeatureBuilder(any_robot, VoxelGrid(any_robot, Scene(())))
    q = any_robot.sample(40, 9)
    got = patch_coverage.distance_beyond_patches(builder, q)
    x, frames, ref = builder(q), any_robot.fk(q, reference=False), any_robot.fk(q)
    res = builder.layout.resolution
    for b, (body, size, start) in enumerate(zip(any_robot.bodies, builder.layout.patch_sizes, builder.layout.offsets)):
        points = np.concatenate([h for h in body.hulls if len(h)])
        for k in range(len(q)):
            (px, py, pz), (qx, qy, qz, qw) = frames[k, b, :3], frames[k, b, 3:]
            rot = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])
            world = np.array([px, py, pz]) + points @ rot.T
            origin = x[k, start + 7:start + 10].astype(np.float64)
            lo, hi = origin - res / 2, origin + (size - 0.5) * res
            expected = np.maximum(lo - world, world - hi).max(axis=1)
            assert np.abs(got[b][k] - expected).max() < 1e-5  # the origin is stored in float32
            centre = np.maximum(lo - ref[k, b, :3], ref[k, b, :3] - hi).max()
            assert centre <= -(size - 1) / 2 * res + 1e-6
    out = tmp_path / "coverage"
    assert patch_coverage.main(["--robot", any_robot.name, "--states", "30", "--out", str(out)]) == 0
    rows = json.loads((tmp_path / "coverage.json").read_text())["bodies"]
    assert "| body | patch |" in (tmp_path / "coverage.md").read_text()
    assert [r["body"] for r in rows] == list(any_robot.body_names)
    assert all(0 <= r["outside_reach"] <= r["outside_cells"] <= 1 for r in rows)


def test_prediction_speed_tiny(tmp_path):
    out = tmp_path / "pred"
    assert prediction_speed.main(["--batch", "1", "16", "--repeats", "2", "--out", str(out)]) == 0
    rows = json.loads((tmp_path / "pred.json").read_text())["rows"]
    assert [r["batch"] for r in rows] == [1, 16]
    assert all(r["max_abs_difference"] < 1e-5 and r["predict_us_per_call"] > 0 for r in rows)


def test_network_speed_tiny(tmp_path):
    out = tmp_path / "net"
    assert network_speed.main(["--batch", "32", "--repeats", "1", "--out", str(out)]) == 0
    rows = json.loads((tmp_path / "net.json").read_text())["rows"]
    assert {r["path"] for r in rows} == {"training path", "fast float32", "fast bfloat16"}
    assert len(rows) == 3 * len(network_speed.ARCHITECTURES)


@pytest.mark.skipif(mbm_dir() is None, reason="MotionBenchMaker problems not found")
def test_plan_benchmark_tiny(tmp_path):
    out = tmp_path / "bench"
    code = plan_benchmark.main(["--problems", str(mbm_dir()), "--families", "table_under_pick", "--ids", "1",
                                "--seeds", "1", "--modes", "exact-default", "exact", "prefilter", "--timeout", "20",
                                "--exact-step", "0.1", "--exact-batch", "--out", str(out)])
    assert code == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    assert {r["mode"] for r in data["runs"]} == {"exact-default", "exact", "prefilter", "exact-step0.1", "exact-batch",
                                                "exact-raw", "exact+simplifier"}
    shortening = data["shortening"]["all problems"]  # the default path against the raw one and OMPL's simplifier's
    by = {r["mode"]: r for r in data["runs"]}
    assert shortening["exact"]["median_length"] == by["exact"]["path_length"] <= by["exact-raw"]["path_length"]
    assert shortening["exact"]["median_time_vs_raw"] == pytest.approx(by["exact"]["seconds"] / by["exact-raw"]["seconds"])
    assert by["exact"]["raw_length"] >= by["exact"]["path_length"] and by["exact"]["trajectory_s"] > 0
    # Every exact path passed the gate; the motions its own search proved come from the cache
    # (checker.forget() between runs: no run is answered from another's certificates).
    assert all(r["certified"] and r["gate_states"] >= 0 for r in data["runs"] if r["mode"] == "exact")
    for r in data["runs"]:
        assert r["solved"] and (r["dense_valid"] or r["mode"] == "exact-default")
    entry = data["summary"]["all"]["prefilter"]
    assert {"success_rate", "median_s", "mean_s", "p95_s", "speedup_mean", "speedup_median_ci95"} <= set(entry)
    assert (tmp_path / "bench.png").stat().st_size > 5000
    search = data["search"]["all"]  # what each search did, per mode
    for mode in ("exact", "exact-batch", "prefilter"):
        run = next(r["search"] for r in data["runs"] if r["mode"] == mode)
        assert run["motions"] > 0 and run["tree_vertices"] >= 2
        # the compiled search draws its own samples; prefilter's first phase (it solves here) is that search
        assert (run["samples"] == 0) == (mode in ("exact", "prefilter"))
        parts = run["seconds"]
        assert parts["motions"] + parts["states"] + parts["samples"] + parts["ompl"] == pytest.approx(parts["search"])
        assert search[mode]["motions"]["mean"] == run["motions"]  # one solved run per mode here
    assert search["prefilter"]["motions_vs_baseline_mean"] > 0
    for r in data["runs"]:  # one query in a new scene: its files, the checker's switch, the warm-up, planning
        network = r["mode"] == "prefilter"
        assert r["scene_read_s"] > 0 and r["checker_scene_s"] > 0
        assert r["end_to_end_s"] == pytest.approx(r["scene_read_s"] + r["checker_scene_s"] + r["seconds"]
                                                  + (r["scene_setup_s"] if network else 0.0))
    configs = data["configs"]  # what each row ran, as plain data
    assert configs["exact-step0.1"]["search"]["search_check"] == "step"
    assert configs["exact-batch"]["search"]["search_check"] == "batch" and configs["exact"]["search"]["search_check"] is None
    assert configs["exact-step0.1"]["search"]["max_step"] == 0.1 and configs["prefilter"]["mode"] == "prefilter"


@pytest.mark.skipif(mbm_dir() is None, reason="MotionBenchMaker problems not found")
def test_plan_benchmark_resumes_and_splits(tmp_path, capsys):
    """A stopped benchmark carries on from its journal (finished problems are not run again, a
    line cut off is run again); --split reports the chosen problems and the held-out ones apart;
    a journal of other arguments is refused, naming the argument."""
    out = tmp_path / "bench"
    args = ["--problems", str(mbm_dir()), "--families", "table_under_pick", "--ids", "1-2", "--seeds", "1",
            "--modes", "exact", "--shortening", "off", "--timeout", "20", "--out", str(out)]
    assert plan_benchmark.main(args) == 0
    journal = tmp_path / "bench.runs.jsonl"
    lines = journal.read_text().splitlines()
    assert len(lines) == 3  # the arguments, then one line per problem
    first = json.loads((tmp_path / "bench.json").read_text())["runs"]
    journal.write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])  # as if stopped while writing problem 2
    assert plan_benchmark.main(args + ["--resume", "--split", "1"]) == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["runs"][0] == first[0]  # problem 1 read back, not planned again
    assert [r["problem"] for r in data["runs"]] == [1, 2]
    assert len(journal.read_text().splitlines()) == 3
    parts = data["parts"]
    assert set(parts) == {"all problems", "problems 1-1", "problems above 1"}
    assert parts["problems 1-1"]["search"]["all"]["exact"]["solved_runs"] == 1
    other = list(args)
    other[other.index("--seeds") + 1] = "2"
    with pytest.raises(SystemExit, match="seeds: 1 there, 2 here"):
        plan_benchmark.main(other + ["--resume"])


@pytest.mark.skipif(mbm_dir() is None, reason="MotionBenchMaker problems not found")
def test_search_share_takes_apart_the_exact_mode_plan(tmp_path):
    """The timed run is plan(mode="exact", search_check="batch"): the same exact checks, search and gate; its parts add up."""
    import planners
    from armfilter import Robot
    from armfilter.exact import ExactChecker

    robot = Robot.load("panda")
    _, _, scene, start, goal, _ = next(plan_benchmark.mbm_problems(mbm_dir(), ["table_under_pick"], [1], robot))
    with ExactChecker(robot, scene) as checker:
        timed = search_share.run(robot, scene, start, goal, checker, seed=2, timeout=20)
        checker.forget()
        result = planners.plan(robot, scene, start, goal, mode="exact", timeout=20, checker=checker,
                               search=SearchConfig(seed=2, search_check="batch"), shorten=False)
    assert timed["solved"] and result.solved and timed["exact_checks"] == result.exact_checks
    assert timed["search_checks"] > 0 and 0 < timed["search_checks_s"] < timed["seconds"]
    assert timed["gate_s"] + timed["search_checks_s"] + timed["rest_s"] == pytest.approx(timed["seconds"])
    out = tmp_path / "share"
    assert search_share.main(["--problems", str(mbm_dir()), "--families", "table_under_pick", "--ids", "1",
                              "--seeds", "1", "--out", str(out)]) == 0
    summary = json.loads((tmp_path / "share.json").read_text())["summary"]["all"]
    assert summary["runs"] == summary["solved"] == 1 and summary["bound_mean"] > 1


def test_ship_model_takes_the_threshold_from_validation_data(tmp_path):
    """The shipped threshold is the lowest swept one that flags at most FREE_FLAG_LIMIT of the
    validation data's free states (recomputed here from the shipped model's own predictions);
    validation data made with the training data's seed (the same scenes) is refused."""
    import numpy as np
    import torch

    from armfilter.cli import main as cli
    from armfilter.data import Dataset, GenerationConfig, generate
    from armfilter.network import NetConfig, Prefilter
    from armfilter.training import TrainConfig, train
    from armfilter.training.evaluate import FREE_FLAG_LIMIT, SWEEP

    generate(GenerationConfig("panda", envs=5, states=256, seed=1), tmp_path / "train", progress=False)
    generate(GenerationConfig("panda", envs=3, states=256, seed=2), tmp_path / "val", progress=False)
    train(tmp_path / "train", tmp_path / "run", NetConfig(head="mlp"), TrainConfig(epochs=3, batch_size=128),
          progress=False)
    model = str(tmp_path / "run" / "model.pt")
    for data, split, name in (("train", "test", "test"), ("val", "all", "val"), ("train", "all", "same")):
        assert cli(["evaluate", "--model", model, "--data", str(tmp_path / data), "--split", split,
                    "--json", str(tmp_path / f"{name}.json")]) == 0
    args = ["--run", str(tmp_path / "run"), "--eval", str(tmp_path / "test.json"), "--out", str(tmp_path / "m.pt")]
    with pytest.raises(SystemExit, match="training data's seed"):
        ship_model.main(args + ["--validation", str(tmp_path / "same.json")])
    assert ship_model.main(args + ["--validation", str(tmp_path / "val.json")]) == 0
    shipped = Prefilter.load(tmp_path / "m.pt")
    val = Dataset(tmp_path / "val")
    pred, true = zip(*((shipped.fast(torch.from_numpy(x)).numpy(), y) for x, y, _ in map(val.load, val.envs)))
    worst, free = np.concatenate(pred).max(axis=1), ~(np.concatenate(true) > 0).any(axis=1)
    flagged = np.array([(worst[free] > t).mean() for t in SWEEP])
    assert shipped.threshold == pytest.approx(SWEEP[np.argmax(flagged <= FREE_FLAG_LIMIT)], abs=1e-9)
    assert shipped.info["test_at_threshold"]["threshold"] == shipped.threshold


def test_benchmark_summary_on_hand_made_runs():
    def run(problem, mode, seconds, checks, solved=True, network=0.0):
        return {"family": "f", "problem": problem, "seed": 0, "mode": mode, "solved": solved, "seconds": seconds,
                "exact_checks": checks, "network_seconds": network, "dense_valid": True if solved else None,
                "scene_setup_s": 0.1, "end_to_end_s": seconds + 0.01 + (0.1 if mode == "prefilter" else 0.0)}

    runs = [run(0, "exact", 2.0, 100), run(0, "prefilter", 1.0, 10),
            run(1, "exact", 4.0, 300), run(1, "prefilter", 1.0, 30, solved=False, network=0.5)]
    s = plan_benchmark.summarize(runs, ["exact", "prefilter"])["f"]
    assert s["exact"]["mean_s"] == 3.0 and s["exact"]["median_s"] == 3.0 and s["exact"]["success_rate"] == 1.0
    assert s["prefilter"]["success_rate"] == 0.5 and s["prefilter"]["mean_exact_checks"] == 20
    assert s["prefilter"]["speedup_mean"] == pytest.approx(3.0) and s["prefilter"]["mean_network_s"] == 0.25
    lo, hi = s["prefilter"]["speedup_mean_ci95"]
    assert lo <= 3.0 <= hi
    assert s["exact"]["median_end_to_end_s"] == pytest.approx(3.01) and s["prefilter"]["median_end_to_end_s"] == pytest.approx(1.11)
    assert plan_benchmark.id_list("1-3,7") == [1, 2, 3, 7]


@pytest.mark.skipif(mbm_dir() is None, reason="MotionBenchMaker problems not found")
def test_compare_planners_writes_ompl_logs_and_a_planner_arena_database(tmp_path):
    import sqlite3

    from experiments import compare_planners
    from experiments.ompl_log import LogFormatError, read_log

    assert compare_planners.main(["--problems", str(mbm_dir()), "--families", "table_pick", "--ids", "1",
                                  "--planners", "RRTConnect", "PRM", "--runs", "2", "--time", "2",
                                  "--out", str(tmp_path)]) == 0
    logs = sorted(tmp_path.glob("*.log"))
    assert [p.name for p in logs] == ["table_pick-0001-exact.log", "table_pick-0001-prefilter.log"]
    log = read_log(logs[0])
    assert log["version"] == "1.7.0" and [p["name"] for p in log["planners"]] == ["geometric_RRTConnect", "geometric_PRM"]
    assert all(len(p["runs"]) == 2 and "time" in p["runs"][0] for p in log["planners"])
    con = sqlite3.connect(str(tmp_path / "benchmark.db"))
    assert con.execute("SELECT count(*) FROM experiments").fetchone()[0] == 2
    assert con.execute("SELECT count(*) FROM runs").fetchone()[0] == 8
    assert con.execute("SELECT count(*) FROM runs WHERE solved = 1").fetchone()[0] == 8
    assert con.execute("SELECT count(*) FROM enums WHERE name = 'status'").fetchone()[0] > 5
    assert "| RRTConnect | prefilter | 2 |" in (tmp_path / "summary.md").read_text()
    assert (tmp_path / "summary.md").read_text().startswith("CPU: ")
    # The schema OMPL's benchmark documentation gives, and the views its statistics script adds.
    schema = {
        "experiments": {"id", "name", "totaltime", "timelimit", "memorylimit", "runcount", "version", "hostname",
                        "cpuinfo", "date", "seed", "setup"},
        "plannerConfigs": {"id", "name", "settings"},
        "enums": {"name", "value", "description"},
        "runs": {"id", "experimentid", "plannerid", "time", "solved", "status"},
        "progress": {"runid", "time"},
        "bestPlannerConfigsPerExperiment": {"plannerid", "experimentid", "avg_solved", "avg_total_time"},
        "bestPlannerConfigs": {"plannerid", "avg_solved", "avg_total_time"},
    }
    for table, columns in schema.items():
        have = {r[1] for r in con.execute(f"PRAGMA table_info({table})")}
        assert columns <= have, (table, columns - have)
    views = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'view'")}
    assert views == {"bestPlannerConfigsPerExperiment", "bestPlannerConfigs"}
    # One row per planner name: one of its configurations, with its mean success and time (search plus
    # simplification, as OMPL counts it).
    stats = {pid: (solved, seconds) for pid, solved, seconds in
             con.execute("SELECT plannerid, AVG(solved), AVG(time + simplification_time) FROM runs GROUP BY plannerid")}
    names = dict(con.execute("SELECT id, name FROM plannerConfigs"))
    best = con.execute("SELECT plannerid, avg_solved, avg_total_time FROM bestPlannerConfigs").fetchall()
    assert sorted(names[pid] for pid, _, _ in best) == sorted(set(names.values()))
    for pid, solved, seconds in best:
        assert (solved, seconds) == pytest.approx(stats[pid])
    per_experiment = con.execute("SELECT count(*) FROM bestPlannerConfigsPerExperiment").fetchone()[0]
    assert per_experiment == 2 * 2  # 2 planners x 2 experiments
    bad = tmp_path / "bad.log"
    bad.write_text("\n".join(logs[0].read_text().splitlines()[:3]))
    with pytest.raises(LogFormatError, match="bad.log"):
        read_log(bad)
