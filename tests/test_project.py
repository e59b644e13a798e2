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
    ci = subprocess.run(["bash", str(REPO / ".ci" / "run"), "--print-command"], capture_output=True, text=True)
    assert ci.stdout.strip() == commands[1]
    assert "python -m venv" in (REPO / ".ci" / "run").read_text()  # in a new virtual environment


def python_blocks(markdown: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", markdown, flags=re.S)


def run_python(script, tmp_path) -> subprocess.CompletedProcess:
    path = tmp_path / "script.py"
    path.write_text(script)
    return subprocess.run([sys.executable, str(path)], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(REPO)})


README_BLOCKS = python_blocks((REPO / "README.md").read_text())


@pytest.mark.parametrize("index", range(len(README_BLOCKS)))
def test_each_python_block_of_the_readme_runs_as_written_on_its_own(tmp_path, index):
    """A reader copies one block into a file in an empty folder: every name it uses is defined
    in it, every call works, and nothing but its own output is printed."""
    out = run_python(README_BLOCKS[index], tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    other = [line for line in out.stderr.splitlines() if line.strip() and "ETA" not in line]  # progress bars
    assert other == [], out.stderr[-3000:]
    assert "Info:" not in out.stdout  # OMPL's log lines are off in the example


def test_the_readme_blocks_run_one_after_another_without_ompl_errors(tmp_path):
    """In one process: the plain OMPL example draws OMPL random numbers before plan() seeds
    OMPL, which OMPL answers with an error line on stderr unless armfilter keeps it quiet."""
    assert len(README_BLOCKS) >= 5
    out = run_python("\n".join(README_BLOCKS), tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Random number generation already started" not in out.stderr and "Error" not in out.stderr, out.stderr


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
    code = "import sys, armfilter.scenes.scene, armfilter.scenes.moveit; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.stdout.strip() == "False", out.stderr
