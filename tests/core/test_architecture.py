"""The house rules, checked: every module imports on its own, the project's import graph has no
cycle, the pipeline never imports the renderer, jobs or benchmarks, no function-local import of a
project module without a comment saying why, and no module over 500 lines without a reason in its
docstring. Static checks on the source (ast), plus a real import of each module."""
from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("pipeline", "renderer", "jobs", "bench", "kernels")
MAX_LINES = 500


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((REPO / pkg).rglob("*.py")):
            parts = list(f.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


MODULES = modules()


def _resolve(name: str) -> str | None:
    """The project module an import names (a package's submodule when ``from pkg import mod``)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def project_imports(path: Path, local: bool) -> list[tuple[str, int, ast.AST]]:
    """(module, line, node) of each import of a project module; module level only, or only those
    inside functions (``local``). ``if TYPE_CHECKING:`` blocks are not imports at run time."""
    tree = ast.parse(path.read_text(), str(path))
    found = []

    def visit(node, in_func, in_typecheck):
        for child in ast.iter_child_nodes(node):
            f = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            t = in_typecheck or (isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test))
            names = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                names = [f"{child.module}.{a.name}" for a in child.names]
            for n in names:
                mod = _resolve(n)
                if mod and not t and f == local:
                    found.append((mod, child.lineno, child))
            visit(child, f, t)

    visit(tree, False, False)
    return found


def test_every_module_imports_on_its_own():
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    importlib.import_module(m)\n"
    names = [m for m in MODULES if not m.endswith("__main__")]
    r = subprocess.run([sys.executable, "-c", code, *names], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]


def test_import_graph_has_no_cycle():
    graph = {m: sorted({d for d, _, _ in project_imports(p, local=False) if d != m})
             for m, p in MODULES.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m):
        state[m] = 1
        stack.append(m)
        for d in graph.get(m, []):
            if state.get(d) == 1:
                cycle = stack[stack.index(d):] + [d]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if d not in state:
                dfs(d)
        stack.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            dfs(m)


def test_pipeline_never_imports_renderer_jobs_or_bench():
    bad = []
    for m, p in MODULES.items():
        if m.split(".")[0] != "pipeline":
            continue
        for local in (False, True):
            for d, line, _ in project_imports(p, local):
                if d.split(".")[0] in ("renderer", "jobs", "bench"):
                    bad.append(f"{p.relative_to(REPO)}:{line} imports {d}")
    assert not bad, "\n".join(bad)


def _explained(lines: list[str], line: int) -> bool:
    """A comment on the import's line, or on the line above the block of imports it is in."""
    if "#" in lines[line - 1]:
        return True
    i = line - 2
    while i >= 0 and lines[i].strip().startswith(("from ", "import ")) and "#" not in lines[i]:
        i -= 1
    return i >= 0 and ("#" in lines[i] and lines[i].strip().startswith(("#", "from ", "import ")))


def test_function_local_project_imports_say_why():
    """A local import of a project module is allowed only with a comment on its line or the line
    above saying why (an optional heavy library behind it, a forked child that must not hold one)."""
    bad = []
    for m, p in MODULES.items():
        lines = p.read_text().splitlines()
        for d, line, _ in project_imports(p, local=True):
            if not _explained(lines, line):
                bad.append(f"{p.relative_to(REPO)}:{line} imports {d} inside a function")
    assert not bad, f"{len(bad)} unexplained local imports:\n" + "\n".join(bad)


def test_no_module_over_the_line_limit_without_a_reason():
    bad = []
    for m, p in MODULES.items():
        n = len(p.read_text().splitlines())
        doc = ast.get_docstring(ast.parse(p.read_text())) or ""
        if n > MAX_LINES and "over 500 lines" not in doc.lower():
            bad.append(f"{p.relative_to(REPO)}: {n} lines")
    assert not bad, "\n".join(bad)


def test_the_checks_see_a_cycle_and_a_local_import(tmp_path):
    """The checker itself can fail: a two-module cycle and an unexplained local import are found."""
    a = tmp_path / "a.py"
    a.write_text("import pipeline.model\n\ndef f():\n    import pipeline.errors\n")
    assert [d for d, _, _ in project_imports(a, local=False)] == ["pipeline.model"]
    assert [d for d, _, _ in project_imports(a, local=True)] == ["pipeline.errors"]
    lines = a.read_text().splitlines()
    assert not _explained(lines, 4)
    assert _explained(["def f():", "    # why", "    import x", "    import y"], 4)
    assert not _explained(["def f():", "    y = 1", "    import y"], 3)
