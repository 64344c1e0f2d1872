"""Start-up cost of the command line: `palum-batch --help`, `palum-batch CMD --help` and
`palum-batch ingest` import no torch (and `--help` nothing heavy). Each check runs in a fresh
interpreter, since this test process has imported everything already."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import click
import pytest

from cli.main import COMMANDS, cli

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "pandas", "pyarrow", "dask", "distributed", "transformers", "matplotlib")


def _run(code: str, *args: str) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON object as its last line."""
    proc = subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


_LOADED = f"""
import json, sys
heavy = {HEAVY!r}
def loaded():
    return sorted({{m.split(".")[0] for m in sys.modules}} & set(heavy))
"""


def test_importing_cli_main_imports_no_torch():
    found = _run(_LOADED + "import cli.main\nprint(json.dumps(loaded()))")
    assert found == [], f"`import cli.main` imports {found}"


def test_help_of_the_group_and_every_command_imports_nothing_heavy():
    code = _LOADED + """
from click.testing import CliRunner
import cli.main
report = {}
for args in (["--help"], *([name, "--help"] for name in cli.main.cli.list_commands(None))):
    result = CliRunner().invoke(cli.main.cli, args)
    assert result.exit_code == 0, (args, result.output)
    report[" ".join(args)] = loaded()
print(json.dumps(report))
"""
    report = _run(code)
    assert set(report) == {"--help"} | {f"{name} --help" for name in COMMANDS}
    assert {args: found for args, found in report.items() if found} == {}


def test_reading_a_bvh_file_imports_no_pandas(tmp_path):
    """`palum-batch rig FILE.bvh` and every other reader of one file: the frame parser hands
    pyarrow's float64 buffer to numpy itself, as ``Array.to_numpy()`` imports pandas on its first
    call (0.17 s; `rig` took 0.46 s with it, 0.24 s without: benchmarks/RESULTS-startup.md)."""
    from pipeline.bvh.write import write_bvh
    from pipeline.rig.synthetic import humanoid_skeleton, procedural_motion

    skeleton = humanoid_skeleton()
    write_bvh(tmp_path / "a.bvh", skeleton, procedural_motion(skeleton, frames=3))
    code = _LOADED + """
from pipeline.bvh.read import read_bvh
import pipeline.bvh.read as bvh
answers = []
real = bvh._frame_values_fast
bvh._frame_values_fast = lambda *a: answers.append(real(*a)) or answers[-1]
skeleton, motion = read_bvh(sys.argv[1])
print(json.dumps({"loaded": loaded(), "fast": answers[-1] is not None, "frames": motion.num_frames}))
"""
    report = _run(code, str(tmp_path / "a.bvh"))
    assert report["fast"] and report["frames"] == 3  # the pyarrow reader read it
    assert "pandas" not in report["loaded"] and "torch" not in report["loaded"], report["loaded"]


def test_ingest_imports_no_torch(tmp_path):
    from pipeline.rig.synthetic import write_example_library

    library = write_example_library(tmp_path / "library", frames=20)
    code = _LOADED + """
from click.testing import CliRunner
import cli.main
ingest = CliRunner().invoke(cli.main.cli, ["ingest", sys.argv[1], "--out", sys.argv[2], "--quiet"])
after_ingest = loaded()
inspect = CliRunner().invoke(cli.main.cli, ["inspect", sys.argv[2]])
print(json.dumps({"ingest": [ingest.exit_code, ingest.output], "after_ingest": after_ingest,
                  "inspect": [inspect.exit_code, inspect.output], "after_inspect": loaded()}))
"""
    report = _run(code, str(library), str(tmp_path / "dataset"))
    assert report["ingest"][0] == 0, report["ingest"][1]
    assert "6 clips written, 0 rejected" in report["ingest"][1]
    assert "torch" not in report["after_ingest"]
    # ingest writes Parquet with pyarrow, which imports pandas itself (pyarrow 26 does so when it
    # builds any Table); it needs none of the rest (workers=1: no Dask either)
    assert set(report["after_ingest"]) <= {"pyarrow", "pandas"}, report["after_ingest"]
    assert report["inspect"][0] == 0, report["inspect"][1]
    assert "torch" not in report["after_inspect"]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_listed_short_help_is_the_commands_own(name):
    """The command list of `palum-batch --help` comes from COMMANDS; it must say what the
    command's own help would, at every width."""
    command = cli.commands[name]
    assert command.name == name
    listed = click.Command(name, help=COMMANDS[name][1])
    for limit in (20, 45, 60, 80, 94, 200, 10_000):
        assert listed.get_short_help_str(limit) == command.get_short_help_str(limit), limit


def test_every_command_module_is_registered():
    """Every click command defined in cli/*.py is in COMMANDS under its own name."""
    defined = {}
    for path in sorted((REPO / "cli").glob("*.py")):
        if path.stem in ("__init__", "main"):
            continue
        module = __import__(f"cli.{path.stem}", fromlist=["_"])
        for attribute, value in vars(module).items():
            if isinstance(value, click.Command):
                defined[value.name] = f"cli.{path.stem}:{attribute}"
    assert defined == {name: target for name, (target, _) in COMMANDS.items()}


@pytest.mark.parametrize("path", sorted(p.name for p in (REPO / "cli").glob("*.py")))
def test_command_modules_import_heavy_libraries_only_inside_functions(path):
    """Module-level imports of cli/*.py stay light, so `palum-batch CMD --help` is fast."""
    tree = ast.parse((REPO / "cli" / path).read_text())
    light = {"__future__", "click", "json", "sys", "time", "shutil", "pathlib", "tomllib", "importlib", "dataclasses",
             "collections", "gettext", "pipeline", "cli", "cli.palum_options", "cli.shared_options", "palum.evaluate.options",
             "pipeline.rig.policy_names"}
    for node in tree.body:
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [("." * node.level) + (node.module or "")]
        else:
            continue
        for name in names:
            assert name in light or name.startswith("collections.") or name == ".", \
                f"cli/{path}: `{ast.unparse(node)}` at module level (import it inside the command function)"
