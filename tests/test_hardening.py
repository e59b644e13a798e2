"""Bad input gets a clear error of armfilter's own (never a silent wrong answer, never a raw
traceback from somewhere else); one test per case found trying armfilter as a new user, and a
fuzz test over malformed scene files and states."""
import json
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml
from conftest import REPO

from armfilter.cli import main
from armfilter.data.generation import GenerationConfig, generate, shard_name
from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.network import Prefilter
from armfilter.network.checkpoint import CheckpointError, read_checkpoint
from armfilter.scenes import Scene, SceneFormatError, read_scene
from experiments.run_statistics import time_statistics
from planners import make_setup, plan
from planners.config import SamplerConfig, SearchConfig
from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

SHIPPED = REPO / "armfilter" / "network" / "models" / "panda.pt"


def cli(*args):
    return subprocess.run([sys.executable, "-m", "armfilter.cli", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("data")
    generate(GenerationConfig("panda", envs=3, states=32), out, progress=False)
    return out


# 1 -------------------------------------------------------------- damaged files are refused
def test_a_damaged_model_is_refused_not_used(tmp_path):
    raw = bytearray(SHIPPED.read_bytes())
    middle = len(raw) // 2
    raw[middle:middle + 2000] = np.random.default_rng(0).integers(0, 256, 2000, dtype=np.uint8).tobytes()
    damaged = tmp_path / "corrupt.pt"
    damaged.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupt.pt: damaged"):
        Prefilter.load(damaged)
    out = cli("evaluate", "--model", str(damaged), "--scenes", str(tmp_path))
    assert out.returncode == 2 and "damaged" in out.stderr and out.stdout == ""
    one_byte = bytearray(SHIPPED.read_bytes())
    one_byte[middle] ^= 0x01
    (tmp_path / "flip.pt").write_bytes(bytes(one_byte))
    with pytest.raises(CheckpointError):
        read_checkpoint(tmp_path / "flip.pt")


def test_an_untrusted_pickle_is_not_unpickled(tmp_path):
    path = tmp_path / "pickled.pt"
    torch.save({"kind": "armfilter.collision_depth_net", "payload": Scene}, path)  # a class, not plain data
    with pytest.raises(CheckpointError, match="does not unpickle them"):
        read_checkpoint(path)


# 3, 6, 7 ------------------------------------------------------- train refuses bad input up front
def test_train_resume_without_a_checkpoint_is_an_error(dataset, tmp_path):
    run = tmp_path / "run"
    out = cli("train", "--data", str(dataset), "--out", str(run), "--resume", "--epochs", "1")
    assert out.returncode == 2 and "--resume" in out.stderr and "does not exist" in out.stderr
    assert not run.exists()


def test_train_with_a_missing_shard_fails_before_training(dataset, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    for p in dataset.iterdir():
        (data / p.name).write_bytes(p.read_bytes())
    (data / shard_name(1)).unlink()
    run = tmp_path / "run"
    out = cli("train", "--data", str(data), "--out", str(run), "--epochs", "1")
    assert out.returncode == 2 and "missing" in out.stderr and shard_name(1) in out.stderr
    assert "epoch" not in out.stdout and not run.exists()


def test_generate_for_an_unknown_robot_leaves_nothing_behind(tmp_path):
    out = cli("generate", "--robot", "ur5", "--out", str(tmp_path / "D"))
    assert out.returncode == 2 and "unknown robot 'ur5'" in out.stderr
    assert not (tmp_path / "D").exists()


@pytest.mark.parametrize("command", [
    ["generate", "--envs", "1", "--states", "4", "--out", "{bad}"],
    ["train", "--data", "{data}", "--out", "{bad}"],
    ["show-voxels", "--out", "{bad}/v.png"],
    ["check", "--states", "8", "--json", "{bad}/r.json"],
    ["evaluate", "--scenes", "{data}", "--json", "{bad}/e.json"],
    ["export-raw", "--data", "{data}", "--out", "{bad}/x.bin"],
    ["demo", "--seeds", "1", "--out", "{bad}/d.png"],
])
def test_unwritable_outputs_are_refused_before_the_work(command, dataset, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("a file, not a folder")
    args = [a.format(bad=f"{afile}/d", data=dataset) for a in command]
    out = cli(*args)
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith("armfilter: error: cannot write") and "afile is a file" in out.stderr
    assert "Traceback" not in out.stderr and out.stdout == ""  # refused before any report was printed


# 4, 5 ---------------------------------------------------------- misuse of the Python API
def test_predict_before_set_scene_is_an_error(panda):
    prefilter = Prefilter.load("panda", robot=panda)
    with pytest.raises(ArmfilterError, match="call Prefilter.set_scene"):
        prefilter.predict(panda.sample(4, 0))
    prefilter.set_scene(Scene(()))
    assert prefilter.predict(panda.sample(4, 0)).shape == (4, 8)


@pytest.mark.parametrize("timeout", [-1, 0, float("nan"), float("inf"), "10", None, True])
def test_plan_refuses_a_timeout_that_is_not_positive(panda, timeout):
    with pytest.raises(ArmfilterError, match="timeout must be a positive number"):
        plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, timeout=timeout)


@pytest.mark.parametrize("after", [-1, float("nan"), float("inf"), 0.05, "10"])
def test_plan_refuses_a_network_after_that_is_not_a_number_of_motions(panda, after):
    with pytest.raises(ArmfilterError, match="network_after must be a number of motions"):
        plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="lazy", search=SearchConfig(network_after=after))


@pytest.mark.parametrize("threshold", [float("nan"), "0.01"])
def test_make_setup_refuses_a_lazy_threshold_that_is_not_a_number(panda, threshold):
    with pytest.raises(ArmfilterError, match="lazy_threshold must be a finite number"):
        make_setup(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="lazy", search=SearchConfig(lazy_threshold=threshold))


@pytest.mark.parametrize("args, message", [
    (["demo", "--seeds", "0"], "--seeds: must be a positive integer, got 0"),
    (["generate", "--out", "x", "--workers", "0"], "--workers: must be a positive integer, got 0"),
    (["generate", "--out", "x", "--workers", "-3"], "--workers: must be a positive integer, got -3"),
    (["check", "--states", "-5"], "--states: must be a positive integer, got -5"),
])
def test_command_line_numbers_are_checked_with_the_options_name(args, message):
    out = cli(*args)
    assert out.returncode == 2 and message in out.stderr


# 8 --------------------------------------------------------------- messages that name the fault
@pytest.mark.parametrize("content, message", [
    ({"obstacles": [{"kind": "box", "name": "b"}]}, "obstacles[0]: missing field(s) ['size', 'position']"),
    ([{"kind": "box"}], "a scene must be a JSON object with 'obstacles', got list"),
    ({"obstacles": [{"kind": "box", "size": "big", "position": [0, 0, 0]}]}, "size must be 3 finite numbers, got 'big'"),
    ({"obstacles": [{"kind": "box", "size": [1, 1, 1], "position": [0, 0, 0], "colour": "red"}]},
     "unknown field(s) ['colour']"),
])
def test_scene_file_errors_name_the_file_and_field(tmp_path, content, message):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(content))
    with pytest.raises(SceneFormatError) as e:
        Scene.load(path)
    assert str(path) in str(e.value) and message in str(e.value)


def test_a_text_file_given_as_a_model_gets_one_clear_line(tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("not a model\n")
    out = cli("evaluate", "--model", str(path), "--scenes", str(tmp_path))
    assert out.returncode == 2
    assert out.stderr.strip() == f"armfilter: error: {path}: not a readable checkpoint (not a complete torch archive)"


# 9 --------------------------------------------------------------- bugs are not dressed as input errors
def test_the_command_line_shows_a_traceback_for_a_bug(monkeypatch):
    import armfilter.cli

    def broken(args):
        raise ValueError("an internal bug")

    monkeypatch.setattr(armfilter.cli, "cmd_robots", broken)
    with pytest.raises(ValueError, match="an internal bug"):
        main(["robots"])


# 13 -------------------------------------------------------------- options checked when given
def test_options_are_checked_when_their_config_is_built(panda):
    """A misspelt option fails where it is written, naming it; a bad value names the option;
    options a mode cannot use are refused by make_setup before any work."""
    with pytest.raises(TypeError, match="unexpected keyword argument 'bacth'"):
        SamplerConfig(bacth=64)
    with pytest.raises(ArmfilterError, match="sampler batch must be a positive integer"):
        SamplerConfig(batch=0)
    for bad, message in [(dict(guarantee="strict"), "guarantee must be one of"), (dict(range=0), "range must be"),
                         (dict(search_check="fast"), "search_check must be one of"), (dict(seed=-1), "seed must be"),
                         (dict(bounds=([0.0] * 7, [0.0] * 7)), "lower < upper"), (dict(max_step=0), "max_step")]:
        with pytest.raises(ArmfilterError, match=message):
            SearchConfig(**bad)
    checker = ExactChecker(panda, DEMO_SCENE)
    with pytest.raises(ArmfilterError, match="mode 'exact' has no prefilter sampler"):
        make_setup(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="exact", checker=checker,
                   search=SearchConfig(sampler=SamplerConfig(batch=64)))
    with pytest.raises(ArmfilterError, match="mode must be one of"):
        make_setup(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="fast", checker=checker)
    with pytest.raises(ArmfilterError, match="search must be a planners.SearchConfig"):
        make_setup(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, checker=checker, search={"seed": 1})


def test_generation_and_training_configs_are_checked_when_built():
    from armfilter.training import TrainConfig

    for bad, message in [(dict(envs=0), "envs must be a positive integer"), (dict(states=2.5), "states must be"),
                         (dict(seed=-1), "seed must be"), (dict(resolution=0), "resolution must be")]:
        with pytest.raises(ArmfilterError, match=message):
            GenerationConfig(**{"robot": "panda", "envs": 1, "states": 4, **bad})
    for bad, message in [(dict(epochs=0), "epochs must be"), (dict(lr=float("nan")), "lr must be"),
                         (dict(test_fraction=1.0), "test_fraction"), (dict(device="tpu"), "device must be one of")]:
        with pytest.raises(ArmfilterError, match=message):
            TrainConfig(**bad)


def test_configs_are_printable_and_stored_as_plain_data():
    search = SearchConfig(seed=3, sampler=SamplerConfig(batch=128))
    assert "seed=3" in repr(search) and "batch=128" in repr(search)
    stored = json.loads(json.dumps(search.to_dict()))
    assert SearchConfig(**{**stored, "sampler": SamplerConfig(**stored["sampler"])}) == search


# 14 -------------------------------------------------------------- one place for each rule
def test_the_robot_fingerprint_is_compared_in_one_place():
    sources = [p for p in list((REPO / "armfilter").rglob("*.py")) + list((REPO / "planners").rglob("*.py"))]
    name = lambda p: p.relative_to(REPO).as_posix()  # noqa: E731
    comparing = sorted(name(p) for p in sources if re.search(r"fingerprint\S* *[!=]=|[!=]= *\S*fingerprint", p.read_text()))
    assert comparing == ["armfilter/robots/model.py"]  # Robot.differences
    raising = sorted(name(p) for p in sources if ".differences(" in p.read_text())
    assert raising == ["armfilter/network/features.py"]  # require_robot


# 15 -------------------------------------------------------------- one median
def test_the_median_of_an_even_number_of_runs_is_the_middle_mean():
    stats = time_statistics([0.107, 0.909])
    assert stats["median_s"] == pytest.approx(0.508) and stats["mean_s"] == pytest.approx(0.508)
    assert time_statistics([3.0, 1.0, 2.0])["median_s"] == 2.0


# fuzz ------------------------------------------------------------ malformed files and states
def malformed_scenes(rng, n):
    """n malformed scene documents: valid ones with one part broken in one of many ways."""
    good = Scene.random(0).to_dict()
    junk = [None, True, 0, -1, 1e400, "x", "", [], {}, [1], [[1, 2, 3]], {"a": 1}, float("nan"), [None] * 3,
            "1,2,3", [1, 2], [1, 2, 3, 4, 5], [0, 0, 0, 0], [True, False, True]]
    for k in range(n):
        doc = json.loads(json.dumps(good))
        target = rng.integers(6)
        value = junk[rng.integers(len(junk))]
        if target == 0:
            doc = value
        elif target == 1:
            doc["obstacles"] = value
        elif target == 2:
            doc["workspace"] = value
        elif target == 3:
            doc["allowed_pairs"] = value
        else:
            ob = doc["obstacles"][rng.integers(len(doc["obstacles"]))]
            field = ["kind", "size", "position", "orientation", "name", "extra"][rng.integers(6)]
            if rng.random() < 0.2:
                ob.pop(field, None)
            else:
                ob[field] = value
        yield doc


def moveit_form(doc):
    """A malformed scene document in the shape of a MoveIt planning scene (a YAML mapping)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("obstacles"), list):
        return {"world": {"collision_objects": doc}}
    objects = []
    for ob in doc["obstacles"]:
        if not isinstance(ob, dict):
            objects.append(ob)
            continue
        objects.append({"id": ob.get("name"), "primitives": [{"type": ob.get("kind"), "dimensions": ob.get("size")}],
                        "primitive_poses": [{"position": ob.get("position"), "orientation": ob.get("orientation")}]})
    return {"world": {"collision_objects": objects}, "allowed_collision_matrix": doc.get("allowed_pairs")}


def test_fuzz_malformed_scene_files_get_only_scene_format_errors(tmp_path):
    rng = np.random.default_rng(0)
    outcomes = {"refused": 0, "accepted": 0}
    for k, doc in enumerate(malformed_scenes(rng, 120)):
        for suffix, text in ((".json", json.dumps(doc)), (".yaml", yaml.safe_dump(moveit_form(doc)))):
            path = tmp_path / f"s{k}{suffix}"
            path.write_text(text)
            try:
                scene = Scene.load(path) if suffix == ".json" else read_scene(path)
            except SceneFormatError as e:
                assert str(path) in str(e) or "obstacle" in str(e)
                outcomes["refused"] += 1
            else:
                # Accepted only if it is a real scene: every obstacle a finite, positive primitive.
                for ob in scene.obstacles:
                    assert np.isfinite(ob.size).all() and min(ob.size) > 0 and np.isfinite(ob.position).all()
                outcomes["accepted"] += 1
    for k, raw in enumerate([b"\xff\xfe\x00garbage", b"{", b"[1, 2", b"key: [unclosed", b"\t- : -"]):
        for suffix in (".json", ".yaml"):
            path = tmp_path / f"raw{k}{suffix}"
            path.write_bytes(raw)
            with pytest.raises(SceneFormatError):
                Scene.load(path) if suffix == ".json" else read_scene(path)
            outcomes["refused"] += 1
    assert sum(outcomes.values()) >= 200 and outcomes["refused"] >= 150


def test_fuzz_malformed_states_get_only_invalid_state_errors_or_false(panda):
    from armfilter.robots import InvalidStateError

    checker = ExactChecker(panda, Scene.random(1))
    prefilter = Prefilter.load("panda", robot=panda)
    prefilter.set_scene(checker.scene)
    rng = np.random.default_rng(1)
    good = panda.sample(1, 0)[0]
    bad_values = [np.nan, np.inf, -np.inf, 1e300, -1e300, 7.0, -7.0]
    cases = []
    for k in range(200):
        q = good.copy()
        kind = k % 5
        if kind == 0:
            q[rng.integers(7)] = bad_values[rng.integers(len(bad_values))]
            cases.append(q.tolist())
        elif kind == 1:
            cases.append(q[: rng.integers(0, 7)].tolist() if rng.random() < 0.5 else q.tolist() + [0.0])
        elif kind == 2:
            cases.append(["a"] * 7 if rng.random() < 0.5 else [None] * 7)
        elif kind == 3:
            cases.append([q.tolist(), q.tolist()])  # two states where one is expected (a batch elsewhere)
        else:
            q[rng.integers(7)] = panda.upper[0] + rng.uniform(0.01, 3)  # outside a limit
            cases.append(q.tolist())
    for values in cases:
        try:
            answer = checker.state_is_valid(values)
        except InvalidStateError:
            pass
        else:
            assert answer is False, values  # never True for an invalid state
        if values and isinstance(values[0], list):
            continue  # a batch of two valid states for the batch calls
        for call in (lambda: checker.is_valid(np.array(values, dtype=object)), lambda: prefilter.predict(values)):
            with pytest.raises(ArmfilterError):
                call()


# 21 ------------------------------------------------------------- found on a fresh install
BAD_ENDS = {"nan": lambda q: [np.nan, *q[1:]], "inf": lambda q: [*q[:3], np.inf, *q[4:]],
            "joint1 = 10 rad": lambda q: [10.0, *q[1:]], "6 values": lambda q: q[:6], "None": lambda q: None,
            "text": lambda q: "q", "a batch": lambda q: [q, q]}


@pytest.mark.parametrize("bad", sorted(BAD_ENDS))
def test_every_checker_entry_point_refuses_a_bad_state_before_any_work(panda, bad):
    from armfilter.robots import InvalidStateError

    checker = ExactChecker(panda, Scene(()))  # empty scene: a motion nobody checked would be "valid"
    a, b = panda.sample(2, 0).tolist()
    q = BAD_ENDS[bad](b)
    calls = {"certify_motion": lambda: checker.certify_motion(a, q),
             "certify_motion (start)": lambda: checker.certify_motion(q, a),
             "certified_fraction": lambda: checker.certified_fraction(a, q),
             "motion_collides": lambda: checker.motion_collides(a, q, 8),
             "first_collision": lambda: checker.first_collision([a, q]),
             "depths": lambda: checker.depths([a, q]),
             "is_valid": lambda: checker.is_valid([a, q])}
    for name, call in calls.items():
        before = checker.checks
        with pytest.raises(InvalidStateError):
            call()
            pytest.fail(f"{name} accepted {bad}")
        assert checker.checks == before, name  # refused before any state was checked
    if bad in ("None", "text", "6 values", "a batch"):
        with pytest.raises(InvalidStateError):
            checker.state_is_valid(q)
    else:
        assert checker.state_is_valid(q) is False


def test_a_motion_past_the_limits_is_checked_when_asked_for(panda):
    """check_limits=False (benchmark goals a little past the URDF's limits) still refuses NaN."""
    checker = ExactChecker(panda, Scene(()))
    q = panda.sample(64, 0)
    a = q[checker.is_valid(q)][0]  # no self-collision; joint 1 turns the whole arm, so past is free too
    past = a.copy()
    past[0] = panda.upper[0] + 1e-4
    assert checker.certify_motion(a, past, check_limits=False).valid
    with pytest.raises(ArmfilterError, match="outside its limits"):
        checker.certify_motion(a, past)
    with pytest.raises(ArmfilterError, match="non-finite"):
        checker.certify_motion(a, [np.nan, *past[1:]], check_limits=False)
    with pytest.raises(ArmfilterError, match="n .* must be a positive integer"):
        checker.motion_collides(a, past, 0, check_limits=False)


@pytest.mark.parametrize("field, value", [("size", [1e100, 1, 1]), ("size", [1e308, 1e308, 1e308]),
                                          ("size", [100.5, 1, 1]), ("position", [0, 0, 1e100])])
def test_obstacles_beyond_the_sane_range_are_refused(tmp_path, field, value):
    from armfilter.scenes.scene import MAX_OBSTACLE_DISTANCE, MAX_OBSTACLE_SIZE

    box = {"kind": "box", "size": [1, 1, 1], "position": [0, 0, 0], field: value}
    path = tmp_path / "scene.json"
    path.write_text(json.dumps({"obstacles": [box]}))
    limit = MAX_OBSTACLE_SIZE if field == "size" else MAX_OBSTACLE_DISTANCE
    with pytest.raises(SceneFormatError, match=f"{field} must .*{limit:g} m"):
        Scene.load(path)
    moveit = {"world": {"collision_objects": [{"id": "big", "primitives": [{"type": "box", "dimensions": box["size"]}],
                                               "primitive_poses": [{"position": box["position"],
                                                                    "orientation": [0, 0, 0, 1]}]}]}}
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(moveit))
    with pytest.raises(SceneFormatError, match=f"{path}.*{field} must"):
        read_scene(path)


def test_the_largest_box_allowed_is_checked_correctly(panda):
    """A 100 m box around the robot: every state collides (a 1e100 box was silently ignored)."""
    from armfilter.scenes.scene import MAX_OBSTACLE_SIZE, Obstacle

    size = (MAX_OBSTACLE_SIZE,) * 3
    with ExactChecker(panda, Scene((Obstacle("box", size, (0.0, 0.0, 0.0)),))) as checker:
        q = panda.sample(64, 5)
        assert not checker.is_valid(q).any() and (checker.depths(q) > 0).any(axis=1).all()


@pytest.mark.parametrize("command", [
    ["check", "--states", "8", "--json", "/proc/armfilter-x.json"],
    ["demo", "--seeds", "1", "--out", "/proc/armfilter-x.png"],
    ["evaluate", "--scenes", "{data}", "--json", "/proc/armfilter-x.json"],
    ["export-raw", "--data", "{data}", "--out", "/proc/armfilter-x.bin"],
    ["show-voxels", "--out", "/proc/armfilter-x.png"],
    ["generate", "--envs", "1", "--states", "4", "--out", "/proc/armfilter-x"],
])
def test_outputs_that_cannot_take_a_file_are_refused_before_the_work(command, dataset):
    out = cli(*[a.format(data=dataset) for a in command])
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith("armfilter: error: cannot write /proc/armfilter-x"), out.stderr
    assert "/proc does not take new files" in out.stderr and out.stdout == ""


def test_a_file_output_in_a_missing_folder_is_refused_and_nothing_is_created(tmp_path):
    missing = tmp_path / "no_such_folder"
    out = cli("show-voxels", "--out", str(missing / "v.png"))
    assert out.returncode == 2 and f"the folder {missing} does not exist" in out.stderr
    assert not missing.exists()


def test_evaluate_refuses_a_threshold_that_is_not_a_finite_number():
    for value in ("nan", "inf"):
        out = cli("evaluate", "--scenes", ".", "--threshold", value)
        assert out.returncode == 2 and "--threshold: must be a finite number" in out.stderr


def test_train_with_a_damaged_shard_fails_before_the_first_step(dataset, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    for p in dataset.iterdir():
        (data / p.name).write_bytes(p.read_bytes())
    damaged = data / shard_name(2)
    damaged.write_bytes(damaged.read_bytes()[:-100] + bytes(100))
    run = tmp_path / "run"
    out = cli("train", "--data", str(data), "--out", str(run), "--epochs", "1")
    assert out.returncode == 2 and "do not match the manifest" in out.stderr and shard_name(2) in out.stderr
    assert "epoch" not in out.stdout and not run.exists()


def test_a_dataset_folder_reused_with_another_config_names_the_fields(dataset):
    with pytest.raises(ArmfilterError) as e:
        generate(GenerationConfig("panda", envs=3, states=64, seed=7), dataset, progress=False)
    message = str(e.value)
    assert "states: 32 there, 64 asked" in message and "seed: 0 there, 7 asked" in message
    assert "envs" not in message and "workspace" not in message  # only what differs


def test_check_times_warm_calls(monkeypatch, tmp_path, capsys):
    """The reported speed is not the first call's (which loads the compiled kernels)."""
    calls = []
    original = ExactChecker.depths

    def counting(self, q, check_limits=True):
        calls.append(len(q))
        return original(self, q, check_limits)

    monkeypatch.setattr(ExactChecker, "depths", counting)
    assert main(["check", "--states", "64", "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert len(calls) >= 4 and "warm" in report["exact_timing"]  # one call for the answer, three timed
    assert "warm calls" in capsys.readouterr().out


def test_every_command_line_default_is_shown_and_train_defaults_to_the_shipped_head():
    import argparse

    from armfilter.cli import build_parser, train_net_config

    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name, command in commands.items():
        text = command.format_help()
        for action in command._actions:
            if action.option_strings and action.default not in (None, False, argparse.SUPPRESS):
                shown = " ".join(map(str, action.default)) if isinstance(action.default, list) else str(action.default)
                assert f"default: {action.default}" in " ".join(text.split()) or shown in text, (name, action.dest)
    assert train_net_config(commands["train"].parse_args(["--data", "d", "--out", "o"])).head == "mlp"
    shipped = {read_checkpoint(p)["net"]["head"] for p in (REPO / "armfilter" / "network" / "models").glob("*.pt")}
    assert shipped == {"mlp"}


def test_the_demo_plans_and_draws_every_mode():
    from planners.demo import DEMO_MODES
    from planners.setup import MODES

    assert set(DEMO_MODES) == set(MODES)


@pytest.mark.parametrize("mode", ["exact", "prefilter", "lazy", "lazy+prefilter", "exact-default"])
def test_a_seeded_run_repeats_its_path_and_counts(panda, mode):
    """The hand-over to the network is by work done (motions), not by the clock: the same seed
    gives the same path, exact checks and predictions (a fresh checker each time)."""
    prefilter = Prefilter.load("panda", robot=panda)
    runs = [plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode=mode, prefilter=prefilter, timeout=20, checker=ExactChecker(panda, DEMO_SCENE), search=SearchConfig(seed=0)) for _ in range(2)]
    assert runs[0].solved and runs[1].solved
    assert np.array_equal(runs[0].path, runs[1].path)
    assert runs[0].exact_checks == runs[1].exact_checks and runs[0].network_states == runs[1].network_states
    assert runs[0].fell_back == runs[1].fell_back and runs[0].pruned == runs[1].pruned
