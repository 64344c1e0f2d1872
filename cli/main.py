"""`palum-batch`: the command-line entry point. Each verb lives in its own module
and only parses options, calls the library and maps its errors to messages.

Commands are registered lazily: :data:`COMMANDS` maps each name to its module and
function and to its one-line help, so ``palum-batch --help`` lists them without
importing any command module, and ``palum-batch CMD`` imports only CMD's module
(which imports torch, pandas and the like only inside the command function)."""

from __future__ import annotations

import importlib
from collections.abc import Iterator, MutableMapping
from gettext import gettext as _

import click

from . import __version__

#: name -> ("module:function", short help). The short help is the first sentence of the
#: command's help text (what click shows in the command list); tests/test_startup.py checks
#: that it matches the command's own.
COMMANDS: dict[str, tuple[str, str]] = {
    "ingest": ("cli.ingest:ingest_command",
               "Ingest Mixamo-style BVH LIBRARIES (folders of <Character>/<Clip>.bvh, or files) into a "
               "Parquet dataset."),
    "inspect": ("cli.ingest:inspect_command",
                "Summarise an ingested DATASET: clips and joints per character, heights, groups, rejects "
                "with reasons, and the manifest."),
    "embed-names": ("cli.embed_names:embed_names_command",
                    "Embed every kept joint name of DATASET and cache the vectors."),
    "splits": ("cli.splits:splits_command",
               "Write the evaluation-split manifest of DATASET (an ingested dataset directory)."),
    "train": ("cli.train:train_command",
              "Train PALUM on DATASET's training clips with the shipped model's recipe (--objective paired, "
              "the default) or the paper's L_rec + 20 L_cyc + 7 L_root (--objective paper)."),
    "retarget": ("cli.retarget:retarget_command",
                 "Retarget every selected clip of --motions onto every --to target; write RESULTS (--out)."),
    "export": ("cli.export:export_command",
               "Write each retargeted clip of RESULTS as OUT/<target>/<source_character>__<clip>.<ext>."),
    "export-bvh": ("cli.export_bvh:export_bvh_command",
                   "Write one BVH per retargeted clip, OUT/<target>/<source_character>__<clip>.bvh."),
    "qa": ("cli.qa:qa_command",
           "Score retargeted BVH files of any tool (OUTPUTS) against their sources (SOURCES), with no ground "
           "truth."),
    "evaluate": ("cli.evaluate:evaluate_command",
                 "Retarget the split manifest's evaluation pairs and score them against the ground truth."),
    "render": ("cli.render:render_command",
               "Render CLIP_OR_RESULT (and each --vs) as stick figures side by side."),
    "repose": ("cli.repose:repose_command",
               "Rewrite IN.bvh onto another rest pose and/or into another joint-naming convention, keeping "
               "every global position."),
    "variants": ("cli.variants:variants_command",
                 "Build renamed and re-posed variants of the split manifest's test characters, with a split "
                 "manifest per variant."),
    "review": ("cli.review:review_command",
               "Write a static review page of RESULTS to OUT: every row's verdict and signals in a table, and "
               "each row's source and output playing side by side."),
    "rig": ("cli.rig:rig_command",
            "Show every joint's body role and group in FILE.bvh, what the auto policy drops and why, and the "
            "heights."),
    "demo": ("cli.demo:demo_command", "Run the whole main job on a built-in procedural example."),
    "diagnose": ("cli.diagnose:diagnose_command",
                 "The collapse check of CHECKPOINT on DATASET: encode the first window of COUNT different "
                 "clips of one character and compare how H varies across clips (the motion) with how it "
                 "varies across frames (the time encoding), and how much the decoded motion changes when H "
                 "is shuffled between clips."),
    "convert-checkpoint": ("cli.convert_checkpoint:convert_checkpoint_command",
                           "Rewrite the format-1 checkpoint OLD as a current one at NEW (NEW may be OLD: "
                           "replaced in place)."),
}


class LazyCommands(MutableMapping):
    """A group's ``commands`` mapping whose entries of :data:`COMMANDS` are imported on first
    access (``commands[name]``, ``commands.get(name)``); iterating, ``len`` and ``in`` import nothing."""

    def __init__(self, table: dict[str, tuple[str, str]]):
        self._table = dict(table)
        self._loaded: dict[str, click.Command] = {}

    def _load(self, name: str) -> click.Command:
        module_name, _, attribute = self._table[name][0].partition(":")
        command = getattr(importlib.import_module(module_name), attribute)
        if command.name != name:
            raise RuntimeError(f"{self._table[name][0]} is the command {command.name!r}, listed as {name!r}")
        self._loaded[name] = command
        return command

    def __getitem__(self, name: str) -> click.Command:
        if name in self._loaded:
            return self._loaded[name]
        if name in self._table:
            return self._load(name)
        raise KeyError(name)

    def __setitem__(self, name: str, command: click.Command) -> None:
        self._loaded[name] = command

    def __delitem__(self, name: str) -> None:
        if name not in self._loaded and name not in self._table:
            raise KeyError(name)
        self._loaded.pop(name, None)
        self._table.pop(name, None)

    def __iter__(self) -> Iterator[str]:
        yield from self._table
        yield from (name for name in self._loaded if name not in self._table)

    def __len__(self) -> int:
        return len(self._table.keys() | self._loaded.keys())

    def __contains__(self, name) -> bool:
        return name in self._table or name in self._loaded

    def listed(self, name: str) -> click.Command:
        """The command if imported already, else a stand-in with just its short help (for listing)."""
        if name in self._loaded:
            return self._loaded[name]
        return click.Command(name, help=self._table[name][1])


class LazyGroup(click.Group):
    """A click group whose commands come from :data:`COMMANDS` and are imported when used."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, commands=LazyCommands(COMMANDS), **kwargs)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # click.Group.format_commands, listing from the table instead of importing every command
        commands = [(name, self.commands.listed(name)) for name in self.list_commands(ctx)]
        commands = [(name, cmd) for name, cmd in commands if not cmd.hidden]
        if commands:
            limit = formatter.width - 6 - max(len(name) for name, _ in commands)
            rows = [(name, cmd.get_short_help_str(limit)) for name, cmd in commands]
            with formatter.section(_("Commands")):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="palum-batch")
def cli() -> None:
    """PALUM motion retargeting for whole mocap libraries.

    \b
    Typical flow:
      palum-batch demo --out demo-out                     # everything on a built-in example
      palum-batch ingest LIBRARY --out data/mixamo --policy mixamo --split san
      palum-batch inspect data/mixamo
      palum-batch embed-names data/mixamo
      palum-batch splits data/mixamo --spec data_manifests/mixamo.toml --out work/splits.json
      palum-batch train data/mixamo --splits work/splits.json --preset small --out work/runs/small

    On the shared Mixamo library, --policy mixamo gives the dataset id that the shipped
    model and split manifest record; the default, auto, keeps the same joints under
    another id.
    """


if __name__ == "__main__":
    cli()
