"""The import graph is the architecture: no module imports another that (through others) imports
it back, the subpackages form layers (robots and scenes, then exact, planning and network, data, training),
and the library never imports the OMPL glue or the experiments."""
import ast

import pytest
from conftest import REPO

PACKAGE = REPO / "armfilter"


def module_name(path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def imports(path) -> set[str]:
    """Every module `path` imports, at any depth of its code (function bodies included)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES)
    return out


GRAPH = {name: {m for m in imports(path) if m in MODULES and m != name} for name, path in MODULES.items()}


def cycle_through(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as a list of nodes, or None (depth-first search)."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert cycle_through({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert cycle_through({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_module_imports_itself_back():
    assert cycle_through(GRAPH) is None, " -> ".join(cycle_through(GRAPH))


def part(module: str) -> str:
    """A module's subpackage (armfilter.exact.hulls -> exact); top-level modules are their own."""
    return module.split(".")[1] if module.count(".") >= 1 else "armfilter"


LAYERS = {"errors": 0, "util": 1, "robots": 2, "scenes": 2, "figures": 3, "exact": 3, "trajectory": 3, "planning": 4, "network": 4,
          "data": 5, "training": 6, "cli": 7}
"""figures (matplotlib drawings of scenes, losses, metrics) sits beside exact: it needs scenes only;
planning (searches compiled over the exact checker's bounds) beside network; trajectory (timing a path
under joint limits) needs the robot only."""


def test_subpackages_form_layers():
    """Each part imports only parts of lower layers (or its own): a change to the exact checker
    can break the network and what is above it, never the robot model or the scenes."""
    assert set(LAYERS) == {part(m) for m in MODULES} - {"armfilter"}
    wrong = sorted(f"{m} imports {n}" for m, deps in GRAPH.items() for n in deps
                   if part(m) != "armfilter" and part(n) != part(m) and LAYERS[part(n)] >= LAYERS[part(m)])
    assert wrong == []


@pytest.mark.parametrize("name", sorted(MODULES))
def test_the_library_never_imports_planners_or_experiments(name):
    outside = {m for m in imports(MODULES[name]) if m.split(".")[0] in ("planners", "experiments")}
    assert outside == set()


def test_every_subpackage_names_its_public_face():
    for init in PACKAGE.glob("*/__init__.py"):
        tree = ast.parse(init.read_text())
        assert ast.get_docstring(tree), init
        assert any(isinstance(n, (ast.Assign, ast.AnnAssign)) and "__all__" in ast.unparse(n) for n in tree.body), init


def test_the_robot_model_never_imports_its_parsers():
    assert {"armfilter.robots.urdf", "armfilter.robots.builtin"} & GRAPH["armfilter.robots.model"] == set()
    assert "armfilter.scenes.moveit" not in GRAPH["armfilter.scenes.scene"]
