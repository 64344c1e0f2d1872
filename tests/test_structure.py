"""Package structure (issue 10): the imports inside palum/ and pipeline/ run one way, the
modules that need no torch do not load it, and no module of pipeline/, palum/ or cli/ is
longer than MAX_LINES."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("palum", "pipeline")
TORCH_FREE = ("pipeline.results", "pipeline.export", "palum.metrics", "palum.report", "palum.render")
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):  # subpackages too (pipeline.names)
            parts = (package, *path.relative_to(REPO / package).with_suffix("").parts)
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that module ``name`` imports anywhere in its file: top level, in
    functions, under ``if TYPE_CHECKING`` (``import a.b``, ``from a.b import c``, ``from .b import c``,
    ``from . import b``)."""
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                for n in range(len(parts), 0, -1):
                    if ".".join(parts[:n]) in known:
                        found.add(".".join(parts[:n]))
                        break
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = package.split(".")
                base = ".".join(up[:len(up) - (node.level - 1)])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            for alias in node.names:
                if f"{base}.{alias.name}" in known:
                    found.add(f"{base}.{alias.name}")
                elif base in known:
                    found.add(base)
    found.discard(name)
    return found


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    cycles, state, stack = [], {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return cycles


def test_import_graph_has_no_cycle():
    modules = _modules()
    graph = {name: _imports(name, path, set(modules)) for name, path in modules.items()}
    # the parser sees what the issue named
    assert "pipeline.results" in graph["palum.retarget"] and "pipeline.results" in graph["pipeline.export"]
    assert {"pipeline.results", "palum.metrics"} <= graph["palum.render"]
    assert {"palum.metrics", "palum.report", "palum.render"} <= graph["palum.evaluate"]
    assert "pipeline.rotations" in graph["pipeline.skeleton"]  # `from . import rotations`
    assert {"pipeline.names.cache", "pipeline.names.normalise"} <= graph["pipeline.names"]
    assert {"pipeline.splits.spec", "pipeline.splits.manifest"} <= graph["pipeline.splits"]
    assert {"palum.retarget_plan", "palum.retarget_worker"} <= graph["palum.retarget"]  # `from . import x as y`
    assert "pipeline.skeleton" in graph["pipeline.names.normalise"]  # `from ..skeleton import ...`
    cycles = _cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)
    # palum.options is the light module of plain option values (EvalOptions), nothing else of palum
    assert not any(m.startswith("palum") and m != "palum.options"
                   for m in graph["pipeline.results"] | graph["palum.metrics"])


def test_cycle_finder_finds_one():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_results_metrics_report_render_load_no_torch():
    code = ("import sys\n" + "".join(f"import {m}\n" for m in TORCH_FREE)
            + "loaded = sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))\n"
            "assert not loaded, loaded[:5]\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_san_bone_split_has_one_name():
    """pipeline/bone_split.py is the SAN bone split; the old pipeline/split.py (beside
    pipeline/splits/, the evaluation splits) is gone and nothing imports it."""
    modules = _modules()
    assert "pipeline.split" not in modules and "pipeline.bone_split" in modules
    assert not [name for name, path in modules.items() if "pipeline.split" in _imports(name, path, set(modules))]


def test_no_module_is_longer_than_max_lines():
    lengths = {path.relative_to(REPO).as_posix(): len(path.read_text(encoding="utf-8").splitlines())
               for package in (*PACKAGES, "cli") for path in sorted((REPO / package).rglob("*.py"))}
    assert len(lengths) > 40 and "pipeline/splits/spec.py" in lengths  # it sees subpackages
    long = {name: n for name, n in lengths.items() if n > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines (split them along their seams): {long}"
