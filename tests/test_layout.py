"""The package's shape: no import cycle, no private name imported across modules, the library
independent of the training tools, a short public surface, no tuning by module globals."""

import ast
import re
from pathlib import Path

import bclfilter

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "bclfilter"


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(p): p for p in PACKAGE.rglob("*.py")}


def _imports(path: Path):
    """``(module imported, names imported from it)`` for every import in the file, including
    those inside functions (a lazy import is still a dependency)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


def _graph() -> dict[str, set[str]]:
    graph = {}
    for mod, path in MODULES.items():
        deps = set()
        for target, names in _imports(path):
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES]
            deps.update(subs)
            if target in MODULES and len(subs) < len(names or [None]):
                deps.add(target)
        graph[mod] = deps - {mod}
    return graph


def _cycle(graph):
    state, stack = {}, []

    def visit(u):
        state[u] = "open"
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                return stack[stack.index(v):] + [v]
            if v not in state and (found := visit(v)):
                return found
        stack.pop()
        state[u] = "done"
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_the_package_has_no_import_cycle():
    assert _cycle(_graph()) is None


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_module_imports_a_private_name_of_another():
    bad = [f"{mod}: from {target} import {n}"
           for mod, path in MODULES.items() for target, names in _imports(path)
           if target.startswith("bclfilter") and target != mod
           for n in names if n.startswith("_") and not n.startswith("__")]
    assert bad == []


def test_the_library_does_not_import_the_training_tools_or_the_source_tree():
    # the rendered suites load weights_tools by name (importlib), with an error that says why
    bad = [f"{mod}: {target}" for mod, path in MODULES.items()
           for target, _ in _imports(path)
           if target.split(".")[0] in ("weights_tools", "benchmarks", "tests")]
    assert bad == []


def test_the_public_surface_is_short_and_every_name_resolves():
    assert len(bclfilter.__all__) <= 15
    for name in bclfilter.__all__:
        assert getattr(bclfilter, name) is not None


def test_no_script_tunes_the_library_through_a_module_global():
    # e.g. ``pipeline.SMALL_N = 0``: a caller passes a PipelineConfig instead
    assign = re.compile(r"^\s*(pipeline|P|graph_conv|gc|core|refine)\.[A-Z][A-Z0-9_]+\s*=[^=]",
                        re.M)
    files = [*(ROOT / "benchmarks").glob("*.py"), *(ROOT / "examples").glob("*.py"),
             *(ROOT / "weights_tools").rglob("*.py"), *PACKAGE.rglob("*.py")]
    assert [str(f.relative_to(ROOT)) for f in files if assign.search(f.read_text())] == []
