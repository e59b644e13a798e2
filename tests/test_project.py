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


DOCUMENTS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
BLOCKS = [(doc.relative_to(REPO).as_posix(), k, block) for doc in DOCUMENTS
          for k, block in enumerate(python_blocks(doc.read_text()))]
README_BLOCKS = [block for doc, _, block in BLOCKS if doc == "README.md"]


def test_the_readme_is_the_front_door():
    assert len((REPO / "README.md").read_text().splitlines()) < 300
    assert len(BLOCKS) >= 6 and {doc for doc, _, _ in BLOCKS} >= {"README.md", "docs/reference.md", "docs/design.md"}


@pytest.mark.parametrize("doc, index, block", BLOCKS, ids=[f"{d}-{k}" for d, k, _ in BLOCKS])
def test_each_python_block_of_the_docs_runs_as_written_on_its_own(tmp_path, doc, index, block):
    """A reader copies one block of the README or docs/ into a file in an empty folder: every
    name it uses is defined in it, every call works, and nothing but its own output is printed."""
    out = run_python(block, tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    other = [line for line in out.stderr.splitlines() if line.strip() and "ETA" not in line]  # progress bars
    assert other == [], out.stderr[-3000:]
    assert "Info:" not in out.stdout  # OMPL's log lines are off in the example


def test_the_plain_ompl_example_then_plan_print_no_ompl_errors(tmp_path):
    """In one process: the plain OMPL example draws OMPL random numbers before plan() seeds
    OMPL, which OMPL answers with an error line on stderr unless armfilter keeps it quiet."""
    ompl_example = next(block for doc, _, block in BLOCKS if "og.SimpleSetup(space)" in block)
    out = run_python(ompl_example + "\n" + README_BLOCKS[0], tmp_path)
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


def test_the_readme_workflow_for_your_own_arm_runs_as_written(tmp_path):
    """The README's URDF -> generate -> train -> evaluate -> demo block, run by bash in an empty
    folder with this interpreter's environment first on PATH."""
    text = (REPO / "README.md").read_text()
    block = next(b for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S) if "armfilter generate --urdf" in b)
    env = {**os.environ, "PATH": os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"],
           "PYTHONPATH": str(REPO)}
    out = subprocess.run(["bash", "-e", "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=900, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "per link: recall" in out.stdout and "xarm6, scene 'demo-shelf'" in out.stdout
    assert (tmp_path / "xarm6.png").stat().st_size > 20_000 and (tmp_path / "xarm6-run" / "model.pt").is_file()


def test_every_package_folder_is_installed():
    """A subpackage missing from pyproject's list works in the editable checkout and fails in a
    real install (as armfilter.planning did once, in CI only). experiments/ is not installed: its
    scripts run from a clone (tests run from the clone's root, where it imports)."""
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {init.parent.relative_to(REPO).as_posix().replace("/", ".")
               for top in ("armfilter", "planners") for init in (REPO / top).rglob("__init__.py")}
    assert folders == listed and not any(p.startswith("experiments") for p in listed)
