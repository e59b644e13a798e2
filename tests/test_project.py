"""The README's commands are what CI runs."""
import re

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
