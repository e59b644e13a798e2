import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from armfilter.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "armfilter.cli", *args], capture_output=True, text=True)


def test_robots_lists_builtins_and_bodies():
    out = run("robots")
    assert out.returncode == 0, out.stderr
    assert "panda: 7 joints, 8 bodies" in out.stdout
    assert "body  tool" in out.stdout and "panda_leftfinger" in out.stdout
    assert "xarm7" in out.stdout


def test_check_reports_and_writes_json(tmp_path):
    path = tmp_path / "report.json"
    out = run("check", "--states", "64", "--seed", "3", "--json", str(path))
    assert out.returncode == 0, out.stderr
    report = json.loads(path.read_text())
    assert report["states"] == 64 and report["obstacles"] == 17
    assert 0 <= report["colliding_state_fraction"] <= 1
    assert set(report["colliding_body_fraction"]) >= {"tool", "panda_link1"}
    assert report["exact_us_per_state"] > 0
    assert "colliding states" in out.stdout


def test_check_on_a_scene_file(tmp_path):
    from armfilter.scenes import Scene

    scene_path = tmp_path / "s.json"
    Scene(()).save(scene_path)
    path = tmp_path / "r.json"
    assert main(["check", "--states", "32", "--scene", str(scene_path), "--json", str(path)]) == 0
    assert json.loads(path.read_text())["obstacles"] == 0


def test_errors_are_reported_with_exit_code_2(capsys):
    assert main(["check", "--robot", "ur5"]) == 2
    assert "built-in robots: kuka_iiwa, panda, xarm7" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:  # argparse refuses it
        main(["check", "--states", "0"])
    assert exit_info.value.code == 2 and "--states: must be a positive integer, got 0" in capsys.readouterr().err
    assert main(["check", "--scene", "missing.json"]) == 2


def test_generate_records_the_voxel_clearance_in_the_layout(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["generate", "--envs", "1", "--states", "16", "--workers", "1", "--voxel-clearance", "0.03",
                 "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["layout"]["clearance"] == 0.03 and manifest["config"]["clearance"] == 0.03
    assert main(["generate", "--envs", "1", "--voxel-clearance", "0", "--out", str(tmp_path / "bad")]) == 2
    assert "clearance must be in (0, 1] metres, got 0.0" in capsys.readouterr().err


def test_show_voxels_writes_a_png(tmp_path):
    path = tmp_path / "fig.png"
    assert main(["show-voxels", "--seed", "1", "--body", "tool", "--out", str(path)]) == 0
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
    assert main(["show-voxels", "--body", "elbow", "--out", str(path)]) == 2


def pybullet_arm(name):
    from pathlib import Path

    import pybullet_data

    return str(Path(pybullet_data.getDataPath()) / name)


@pytest.mark.parametrize("urdf, dof, bodies", [("kuka_iiwa/model.urdf", 7, 7), ("xarm/xarm6_robot.urdf", 6, 6)])
def test_check_and_show_voxels_take_your_own_urdf(tmp_path, urdf, dof, bodies):
    """Any arm from the command line: the report names its bodies, the figure draws one of them."""
    path = tmp_path / "r.json"
    assert main(["check", "--urdf", pybullet_arm(urdf), "--states", "64", "--json", str(path)]) == 0
    report = json.loads(path.read_text())
    assert len(report["colliding_body_fraction"]) == bodies and report["states"] == 64
    from armfilter.robots import RobotSpec

    robot = RobotSpec(urdf=pybullet_arm(urdf)).build()
    assert robot.dof == dof and report["robot"] == robot.name
    png = tmp_path / "v.png"
    assert main(["show-voxels", "--urdf", pybullet_arm(urdf), "--body", robot.body_names[-1], "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_robot_options_are_checked_before_any_work(capsys, tmp_path):
    kuka = pybullet_arm("kuka_iiwa/model.urdf")
    assert main(["check", "--tip-link", "lbr_iiwa_link_7"]) == 2
    assert "--tip-link, --joint-values and --allowed-pairs go with --urdf" in capsys.readouterr().err
    assert main(["check", "--urdf", kuka, "--joint-values", "a"]) == 2
    assert "--joint-values: 'a' is not joint=value" in capsys.readouterr().err
    assert main(["check", "--urdf", kuka, "--allowed-pairs", "lbr_iiwa_link_1"]) == 2
    assert "--allowed-pairs: 'lbr_iiwa_link_1' is not link:link" in capsys.readouterr().err
    assert main(["check", "--urdf", str(tmp_path / "none.urdf")]) == 2
    assert "URDF not found" in capsys.readouterr().err
    assert main(["check", "--urdf", kuka, "--tip-link", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_a_robot_spec_round_trips_and_refuses_mixed_options():
    from armfilter.errors import ArmfilterError
    from armfilter.robots import RobotSpec

    spec = RobotSpec.parse(urdf=pybullet_arm("kuka_iiwa/model.urdf"), tip_link="lbr_iiwa_link_7",
                           allowed_pairs="lbr_iiwa_link_1:lbr_iiwa_link_3")
    assert RobotSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    assert spec.build().fingerprint == RobotSpec.from_dict(spec.to_dict()).build().fingerprint
    with pytest.raises(ArmfilterError, match="takes no tip link"):
        RobotSpec(builtin="panda", tip_link="panda_link7")
    with pytest.raises(ArmfilterError, match="not both or neither"):
        RobotSpec()


def test_a_tiny_model_for_a_six_joint_arm_from_the_command_line_plans(tmp_path, capsys):
    """URDF -> generate -> train -> evaluate -> plan with the network: the 6-joint xArm6 of
    pybullet_data, two environments and one epoch; the model records its robot and layout, and
    is refused for another robot with a message naming both."""
    import numpy as np

    import planners
    from armfilter.data.dataset import Dataset
    from armfilter.errors import ArmfilterError
    from armfilter.exact import ExactChecker
    from armfilter.network import Prefilter
    from armfilter.network.checkpoint import read_checkpoint
    from armfilter.robots import RobotSpec
    from armfilter.scenes import Scene
    from planners.config import SearchConfig

    xarm6 = pybullet_arm("xarm/xarm6_robot.urdf")
    data, run = tmp_path / "data", tmp_path / "run"
    assert main(["generate", "--urdf", xarm6, "--envs", "2", "--states", "64", "--workers", "1",
                 "--out", str(data)]) == 0
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["robot"]["source"]["urdf"] == str(Path(xarm6).resolve())
    assert len(manifest["layout"]["bodies"]) == 6
    assert main(["train", "--data", str(data), "--out", str(run), "--epochs", "1", "--batch-size", "64"]) == 0
    assert main(["evaluate", "--model", str(run / "model.pt"), "--data", str(data), "--split", "all"]) == 0
    assert "per link: recall" in capsys.readouterr().out
    tuned = tmp_path / "tuned"  # fine-tuning: the model's own weights and architecture go on
    assert main(["train", "--data", str(data), "--out", str(tuned), "--epochs", "1", "--batch-size", "64",
                 "--init", str(run / "model.pt"), "--miss-weight", "4"]) == 0
    record = read_checkpoint(tuned / "model.pt")["info"]
    assert record["init"]["sha256"] == read_checkpoint(run / "model.pt")["sha256"]
    assert record["train_config"]["miss_weight"] == 4
    capsys.readouterr()
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "t2"), "--init", "panda"]) == 2
    assert "made for robot 'panda'" in capsys.readouterr().err  # the shipped Panda model, not this arm's
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "t3"), "--init", str(run / "model.pt"),
                 "--widths", "64", "6"]) == 2
    assert "brings its own architecture: leave out --widths" in capsys.readouterr().err
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "t4"), "--init", "nowhere"]) == 2
    assert "no model 'nowhere': not a file, and the shipped models are" in capsys.readouterr().err
    assert not any((tmp_path / name).exists() for name in ("t2", "t3", "t4"))
    prefilter = Prefilter.load(run / "model.pt")
    robot = prefilter.robot
    scene = Scene.random(1)
    prefilter.set_scene(scene)
    assert robot.dof == 6 and prefilter.predict(robot.sample(4, 0)).shape == (4, 6)
    with ExactChecker(robot, scene) as checker:
        q = robot.sample(64, np.random.default_rng(0))
        q = q[checker.is_valid(q)]
    result = planners.plan(robot, scene, q[0], q[1], mode="prefilter", prefilter=prefilter, timeout=20,
                           search=SearchConfig(network_after=0))
    assert result.solved and result.dense_check.valid and result.network_states > 0
    moved = tmp_path / "moved"  # the same files elsewhere: the same robot (content, not paths)
    shutil.copytree(Path(xarm6).parent, moved)
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "run2"), "--epochs", "1", "--batch-size", "64",
                 "--urdf", str(moved / Path(xarm6).name)]) == 0
    manifest["robot"]["source"]["urdf"] = str(tmp_path / "gone.urdf")
    (data / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ArmfilterError, match="gone.urdf, which is not there: pass that robot"):
        Dataset(data)
    kuka = RobotSpec(urdf=pybullet_arm("kuka_iiwa/model.urdf")).build()
    with pytest.raises(ArmfilterError, match=f"made for robot '{robot.name}' \\(6 joints\\), not this "
                                             f"'{kuka.name}' \\(7 joints\\)"):
        Prefilter.load(run / "model.pt", robot=kuka)
