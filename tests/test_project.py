"""The README's commands are what CI runs."""
import os
import re
import subprocess
import sys

import pytest

from conftest import REPO


def readme_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    quickstart = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(?:bash|sh)?\n(.+?)\n```", quickstart, flags=re.S)


def test_quickstart_is_two_commands_and_ci_runs_the_test_one():
    commands = readme_commands()
    assert len(commands) == 2 and all("\n" not in c for c in commands)
    assert "pytest" in commands[1]
    assert commands[1] in (REPO / ".ci" / "run").read_text()


def test_library_never_imports_planners_or_experiments():
    for path in (REPO / "armfilter").rglob("*.py"):
        text = path.read_text()
        assert not re.search(r"^\s*(from|import)\s+(planners|experiments)\b", text, flags=re.M), path


def python_blocks(markdown: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", markdown, flags=re.S)


def test_every_python_block_of_the_readme_runs_as_written(tmp_path):
    """The README's Python blocks, in order, as one script (later blocks use earlier names),
    run in an empty folder: every name they use is defined, every call works."""
    blocks = python_blocks((REPO / "README.md").read_text())
    assert len(blocks) >= 5
    script = tmp_path / "readme.py"
    script.write_text("\n".join(blocks))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                         env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "pybullet build time" not in out.stderr
    assert "Info:" not in out.stdout  # OMPL's log lines are off in the example


@pytest.mark.parametrize("problems", ["mbm", "none"])
def test_plain_ompl_example_file_plans_and_certifies(tmp_path, problems):
    """On the MBM problem when the files are there, on the built-in demo problem when not."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    if problems == "none":
        env["ARMFILTER_MBM"] = str(tmp_path / "absent")
    out = subprocess.run([sys.executable, "-m", "planners.example_plain_ompl"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "continuous check passed" in out.stdout and "samples from PrefilterSampler" in out.stdout


def test_commands_keep_pybullets_banner_off_stderr():
    out = subprocess.run([sys.executable, "-m", "armfilter.cli", "check", "--states", "16"], capture_output=True,
                         text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""


def test_importing_the_scene_module_does_not_import_torch():
    code = "import sys, armfilter.scene, armfilter.moveit; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.stdout.strip() == "False", out.stderr
