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
TORCH_FREE = ("pipeline.store.results", "pipeline.store.export", "palum.evaluate.metrics", "palum.evaluate.report", "palum.evaluate.render")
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
    assert "pipeline.store.results" in graph["palum.retarget.library"] and "pipeline.store.results" in graph["pipeline.store.export"]
    assert {"pipeline.store.results", "palum.evaluate.metrics"} <= graph["palum.evaluate.render"]
    assert {"palum.evaluate.metrics", "palum.evaluate.report", "palum.evaluate.render"} <= graph["palum.evaluate.run"]
    assert "pipeline.rig.rotations" in graph["pipeline.rig.skeleton"]  # `from . import rotations`
    assert {"pipeline.names.cache", "pipeline.names.normalise"} <= graph["pipeline.names"]
    assert {"pipeline.splits.spec", "pipeline.splits.manifest"} <= graph["pipeline.splits"]
    assert {"palum.retarget.plan", "palum.retarget.worker"} <= graph["palum.retarget.library"]  # `from . import x as y`
    assert "pipeline.rig.skeleton" in graph["pipeline.names.normalise"]  # `from ..skeleton import ...`
    cycles = _cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)
    # palum.evaluate.options is the light module of plain option values (EvalOptions), nothing else of palum
    assert not any(m.startswith("palum") and m != "palum.evaluate.options"
                   for m in graph["pipeline.store.results"] | graph["palum.evaluate.metrics"])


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
    """pipeline/rig/bone_split.py is the SAN bone split; the old pipeline/split.py (beside
    pipeline/splits/, the evaluation splits) is gone and nothing imports it."""
    modules = _modules()
    assert "pipeline.split" not in modules and "pipeline.rig.bone_split" in modules
    assert not [name for name, path in modules.items() if "pipeline.split" in _imports(name, path, set(modules))]


def test_no_module_is_longer_than_max_lines():
    lengths = {path.relative_to(REPO).as_posix(): len(path.read_text(encoding="utf-8").splitlines())
               for package in (*PACKAGES, "cli") for path in sorted((REPO / package).rglob("*.py"))}
    assert len(lengths) > 40 and "pipeline/splits/spec.py" in lengths  # it sees subpackages
    long = {name: n for name, n in lengths.items() if n > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines (split them along their seams): {long}"


#: The stages (issue 19): every module of pipeline/ and palum/ lives in one of these folders.
STAGES = {"pipeline": {"bvh", "rig", "scene", "store", "names", "splits", "quality"},
          "palum": {"model", "train", "retarget", "evaluate"}}


def test_the_folders_show_the_stages():
    """pipeline/ and palum/ hold no module of their own, only their stage folders, each with a
    docstring that says what it holds."""
    for package, stages in STAGES.items():
        root = REPO / package
        loose = sorted(p.name for p in root.glob("*.py") if p.name != "__init__.py")
        assert not loose, f"{package}/ modules outside a stage folder: {loose}"
        folders = {p.name for p in root.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
        assert folders == stages, (package, folders ^ stages)
        for stage in stages:
            doc = ast.get_docstring(ast.parse((root / stage / "__init__.py").read_text(encoding="utf-8")))
            assert doc and len(doc) > 30, f"{package}/{stage}/__init__.py says nothing of what it holds"


def test_no_pipeline_module_loads_torch():
    """Every module of pipeline/ imports without torch (the data side never needs it; the name
    encoder's T5 path loads it inside functions)."""
    names = sorted(m for m in _modules() if m.startswith("pipeline"))
    code = ("import sys\n" + "".join(f"import {m}\n" for m in names)
            + "loaded = sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))\n"
            "assert not loaded, loaded[:5]\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


#: The modules that read Parquet files themselves: the dataset's and results' one reader, and the
#: name cache's own file.
PARQUET_READERS = {"pipeline/store/shards.py", "pipeline/names/cache.py"}
_READ_CALLS = {("pq", "read_table"), ("pq", "read_schema"), ("pq", "read_metadata"), ("pq", "ParquetFile"),
               ("pads", "dataset"), ("pd", "read_parquet"), ("pandas", "read_parquet")}


def _attribute_uses(pairs: set[tuple[str, str]], allowed: set[str]) -> list[str]:
    """``module.attribute`` uses (``pq.read_table``) of ``pairs`` in the project's modules outside
    ``allowed`` (paths), as ``path:line module.attribute``."""
    found = []
    for package in (*PACKAGES, "cli"):
        for path in sorted((REPO / package).rglob("*.py")):
            name = path.relative_to(REPO).as_posix()
            if name in allowed:
                continue
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                        and (node.value.id, node.attr) in pairs):
                    found.append(f"{name}:{node.lineno} {node.value.id}.{node.attr}")
    return found


def test_only_the_store_reads_parquet_files():
    """Clip shards, skeleton rows and result parts are read through pipeline.store.shards
    (read_table, read_schema, row_count), nowhere else."""
    offenders = _attribute_uses(_READ_CALLS, PARQUET_READERS)
    assert not offenders, "Parquet read outside pipeline.store.shards: " + ", ".join(offenders)


#: The modules that rename files into place themselves: the one atomic-write helper and the landing
#: of a staged shard already flushed to disk.
RENAMERS = {"pipeline/store/atomic.py", "pipeline/store/shards.py"}


def test_files_are_written_through_the_one_atomic_helper():
    """Every other writer goes through pipeline.store.atomic (atomic_path, atomic_write_bytes,
    atomic_write_text): no os.replace or os.rename of its own."""
    offenders = _attribute_uses({("os", "replace"), ("os", "rename")}, RENAMERS)
    assert not offenders, "renames outside pipeline.store.atomic: " + ", ".join(offenders)
