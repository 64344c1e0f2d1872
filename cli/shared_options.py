"""The options several commands share, in one table: each option's default, type and help, the
commands that have it, and why the others that might expect it do not. The commands take these
options from here (``@shared("--device")``); tests/test_first_hour.py checks every command
against the table."""

from __future__ import annotations

from dataclasses import dataclass, field

import click


@dataclass(frozen=True)
class SharedOption:
    help: str
    commands: tuple[str, ...]                       # the commands that have the option
    without: dict[str, str] = field(default_factory=dict)  # command -> why it has not
    default: object = None
    type: object = None
    is_flag: bool = False
    metavar: str | None = None


SHARED: dict[str, SharedOption] = {
    "--device": SharedOption(
        help="Torch device: auto (cuda where CUDA is available, else cpu), cpu, cuda or cuda:N.",
        default="auto", commands=("evaluate", "retarget", "train"),
        without={"demo": "six short generated clips: it runs on cpu",
                 "diagnose": "one window of each of --clips clips: it runs on cpu"}),
    "--workers": SharedOption(
        help="Processes of a local Dask cluster; 1 runs in this process.",
        default=1, type=click.IntRange(min=1), commands=("evaluate", "ingest", "retarget", "variants"),
        without={"train": "several processes train with torchrun (DDP), not Dask"}),
    "--scheduler": SharedOption(
        help="Address of an existing Dask scheduler (tcp://host:8786); overrides --workers.",
        metavar="ADDRESS", commands=("ingest", "retarget"),
        without={"evaluate": "not wired yet: evaluate retargets in this process or on --workers local "
                             "processes, and scores and renders in this process",
                 "variants": "its ingest runs on --workers local processes only"}),
    "--quiet": SharedOption(
        help="No progress bar (off a terminal the bar is a line every few seconds at most).",
        is_flag=True, commands=("ingest", "qa", "retarget", "train"),
        without={"evaluate": "it has no bar: one line per stage, on stderr"}),
}


def counted(n: int, word: str) -> str:
    """``1 file``, ``2 files``: the count wording every command prints."""
    return f"{n} {word}{'' if n == 1 else 's'}"


def shared(name: str, more_help: str = ""):
    """The decorator adding the shared option ``name``; ``more_help`` is appended to its help."""
    option = SHARED[name]
    kwargs: dict = {"help": f"{option.help} {more_help}".strip()}
    if option.is_flag:
        kwargs["is_flag"] = True
    else:
        kwargs.update(default=option.default, show_default=option.default is not None)
        if option.type is not None:
            kwargs["type"] = option.type
        if option.metavar:
            kwargs["metavar"] = option.metavar
    return click.option(name, **kwargs)


def options_table() -> str:
    """The table as Markdown (README's "Options every command shares" section)."""
    lines = ["| option | default | commands | not on |", "|---|---|---|---|"]
    for name, option in SHARED.items():
        default = "off" if option.is_flag else ("none" if option.default is None else str(option.default))
        without = "; ".join(f"`{c}`: {why}" for c, why in option.without.items())
        lines.append(f"| `{name}` | `{default}` | {', '.join(f'`{c}`' for c in option.commands)} | {without} |")
    return "\n".join(lines)
