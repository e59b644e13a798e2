import json
import subprocess
import sys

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
    assert "built-in robots: panda, xarm7" in capsys.readouterr().err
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
