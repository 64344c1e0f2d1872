"""Evaluation variants of the test characters with exact ground truth (issue 9, item 6).

A variant spec (TOML, ``data_manifests/variants.toml``) lists variants, each a renaming into
another joint-naming convention and/or a change of the rest pose (the upper arms lowered by
``a_pose`` degrees). :func:`build_variants` applies each one to the split manifest's test
characters, clip by clip, with :mod:`pipeline.rig.repose` (exact: every joint's global position in
every frame is unchanged), so the variant character's own clip is the exact ground truth for
any motion retargeted onto it.

What :func:`build_variants` writes into OUT::

    library/<Character>/<Clip>.bvh             the pairs' source characters, as stored in DATASET
    library/<Character>@<variant>/<Clip>.bvh   each test character's clips on each variant
    dataset/                                   that library ingested (``auto`` policy, native rate)
    unmodified.json                            the pairs onto the test characters themselves
    <variant>.json                             the same pairs, each target replaced by its variant
    variants.json                              what was built and the ground-truth check

The pairs are the manifest's evaluation pairs whose target is a test character (the uc+sm and
uc+um cells), sources unchanged; ``limit`` keeps at most that many, stratified over the
cells, characters and clips as ``palum-batch evaluate --limit-pairs`` does. Every character, the
originals included, goes through the same write / ingest path, so ``unmodified.json`` scored on
OUT/dataset is the like-for-like baseline of each variant. A variant's manifest keeps the
original character's topology signature (renaming changes names, not the structure), so each
pair stays in its intra / cross cell.

Clips are rebuilt from the dataset's stored kept skeletons and motions (local rotations and the
root position); the ground-truth check compares every ingested clip's global positions with the
stored positions of the clip it came from, relative to the character's height.
"""

from __future__ import annotations

import json
import os
import re
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

RENAMINGS = ("mixamo", "ue5", "rigify")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")
#: Largest allowed global-position change of a rebuilt clip, in character heights (the BVH text
#: keeps 6 decimals; measured changes are about 1e-7 of the height).
GROUND_TRUTH_TOLERANCE = 1e-5


class VariantError(ValueError):
    """A variant spec, manifest or dataset that cannot give variants; the message names the file."""


@dataclass(frozen=True)
class Variant:
    """One variant: ``rename`` (``mixamo``: names unchanged, ``ue5``, ``rigify``), ``a_pose``
    (degrees the upper arms are lowered in the rest pose; 0 leaves the rest pose) and
    ``world_rotate`` (``AXIS:DEGREES`` specs, :func:`pipeline.rig.repose.parse_world_rotation`,
    composed in order: the whole rig and motion turned into another world convention, so its
    ground truth is the original positions turned the same way), ``rest`` ("none": the rest pose
    that is no pose, :func:`pipeline.rig.no_pose.no_pose_layout`, with a ``floor_root`` "still" or
    "moving"; the global positions kept)."""

    name: str
    rename: str = "mixamo"
    a_pose: float = 0.0
    world_rotate: tuple[str, ...] = ()
    rest: str = ""          # "none": the MotionBuilder layout (pipeline.rig.no_pose), after the A-pose
    floor_root: str = "still"  # with rest = "none": the floor root stands still or carries the path

    def world(self) -> np.ndarray:
        """(3, 3) the world rotation of ``world_rotate`` (the identity when empty)."""
        from pipeline.rig.repose import parse_world_rotation

        world = np.eye(3)
        for spec in self.world_rotate:
            world = parse_world_rotation(spec) @ world
        return world

    def character(self, base: str) -> str:
        """The variant's name for test character ``base``: ``<base>@<name>``."""
        return f"{base}@{self.name}"


def parse_variant_spec(data, where: str = "variant spec") -> list[Variant]:
    """The variants of a parsed spec (``{"variant": [{name, rename, a_pose}, ...]}``); raises
    :class:`VariantError` naming ``where`` and the key at fault."""
    if not isinstance(data, dict):
        raise VariantError(f"{where}: expected a table with [[variant]] entries")
    unknown = sorted(set(data) - {"variant"})
    if unknown:
        raise VariantError(f"{where}: unknown key {unknown[0]!r} (expected only [[variant]] tables)")
    entries = data.get("variant")
    if not isinstance(entries, list) or not entries:
        raise VariantError(f"{where}: no variants (add [[variant]] tables with name, rename and a_pose)")
    variants, names = [], set()
    for i, entry in enumerate(entries):
        at = f"{where}: variant[{i}]"
        if not isinstance(entry, dict):
            raise VariantError(f"{at}: expected a table")
        extra = sorted(set(entry) - {"name", "rename", "a_pose", "world_rotate", "rest", "floor_root"})
        if extra:
            raise VariantError(f"{at}: unknown key {extra[0]!r} (keys: name, rename, a_pose, world_rotate, rest, "
                               "floor_root)")
        rest, floor_root = entry.get("rest", ""), entry.get("floor_root", "still")
        if rest not in ("", "none"):
            raise VariantError(f"{at}.rest: {rest!r} must be \"none\" (the MotionBuilder layout) or left out")
        if floor_root not in ("still", "moving"):
            raise VariantError(f"{at}.floor_root: {floor_root!r} must be \"still\" or \"moving\"")
        name = entry.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise VariantError(f"{at}.name: {name!r} is not a variant name (letters, digits, '-', '_')")
        if name in names or name == "unmodified":
            raise VariantError(f"{at}.name: {name!r} is "
                               + ("taken by the baseline manifest" if name == "unmodified" else "given twice"))
        names.add(name)
        rename = entry.get("rename", "mixamo")
        if rename not in RENAMINGS:
            raise VariantError(f"{at}.rename: {rename!r} is not one of {', '.join(RENAMINGS)}")
        a_pose = entry.get("a_pose", 0)
        if isinstance(a_pose, bool) or not isinstance(a_pose, (int, float)) or not -90 <= a_pose <= 90:
            raise VariantError(f"{at}.a_pose: {a_pose!r} must be a number of degrees in [-90, 90]")
        world_rotate = entry.get("world_rotate", [])
        if isinstance(world_rotate, str):
            world_rotate = [world_rotate]
        if not isinstance(world_rotate, list) or not all(isinstance(w, str) for w in world_rotate):
            raise VariantError(f"{at}.world_rotate: expected a list of \"AXIS:DEGREES\" strings, got {world_rotate!r}")
        from pipeline.rig.rename import ReposeError
        from pipeline.rig.repose import parse_world_rotation
        for spec in world_rotate:
            try:
                parse_world_rotation(spec)
            except ReposeError as error:
                raise VariantError(f"{at}.world_rotate: {error}") from None
        if rename == "mixamo" and a_pose == 0 and not world_rotate and not rest:
            raise VariantError(f"{at}: variant {name!r} changes nothing (give rename = \"ue5\"/\"rigify\", "
                               "a non-zero a_pose, world_rotate and/or rest = \"none\")")
        variants.append(Variant(name, rename, float(a_pose), tuple(world_rotate), rest, floor_root))
    return variants


def load_variant_spec(path: str | os.PathLike) -> list[Variant]:
    """The variants of the TOML spec at ``path`` (:func:`parse_variant_spec`)."""
    shown = os.fspath(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise VariantError(f"{shown}: variant spec not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise VariantError(f"{shown}: cannot read the variant spec: {error}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise VariantError(f"{shown}: not valid TOML: {error}") from None
    return parse_variant_spec(data, shown)


# ---------------------------------------------------------------------------------------------
# Clips


def stored_motion(skeleton, clip):
    """The :class:`pipeline.rig.skeleton.Motion` of a stored clip on its kept ``skeleton``
    (:func:`pipeline.store.dataset.clip_motion`)."""
    from pipeline.store.dataset import clip_motion

    return clip_motion(skeleton, clip)


def apply_variant(skeleton, motion, variant: Variant):
    """``(skeleton, motion)`` on ``variant``: arms lowered by ``a_pose`` degrees
    (:func:`pipeline.rig.repose.a_pose_rotations`, exact), with ``rest = "none"`` the MotionBuilder
    layout (:func:`pipeline.rig.no_pose.no_pose_layout`, exact), the world turned by ``world_rotate``
    (:func:`pipeline.rig.repose.rotate_world`, exact), then the joints renamed."""
    from pipeline.rig.repose import a_pose_rotations, repose, rotate_world
    from pipeline.rig.rename import load_rename_mapping

    if variant.a_pose:
        skeleton, motion = repose(skeleton, motion, a_pose_rotations(skeleton, variant.a_pose))
    if variant.rest == "none":
        from pipeline.rig.no_pose import no_pose_layout

        skeleton, motion = no_pose_layout(skeleton, motion, floor=variant.floor_root, twist_seed=0)
    if variant.world_rotate:
        skeleton, motion = rotate_world(skeleton, motion, variant.world())
    if variant.rename != "mixamo":
        skeleton = load_rename_mapping(variant.rename).apply(skeleton)
    return skeleton, motion


# ---------------------------------------------------------------------------------------------
# Manifests


def _limited(pairs: list[tuple[str, dict]], limit: int | None) -> list[tuple[str, dict]]:
    """At most ``limit`` of ``pairs`` ((scenario, pair) in manifest order), stratified over the
    cells, character pairs, characters and clips as ``palum.evaluate.run.limit_pairs`` does
    (:func:`pipeline.splits.pair_sampling.stratified_indices`)."""
    from pipeline.splits.pair_sampling import stratified_indices

    chosen = stratified_indices([(s, p["kind"]) for s, p in pairs], [p["source_character"] for _, p in pairs],
                                [p["source_clip"] for _, p in pairs], [p["target_character"] for _, p in pairs],
                                limit)
    return [pairs[i] for i in chosen]


def target_test_pairs(manifest, limit: int | None = None) -> list[tuple[str, dict]]:
    """(scenario, pair dict) of the manifest's evaluation pairs whose target is a test character."""
    from pipeline.splits import SCENARIOS

    test = set(manifest.characters_test)
    pairs = [(s, dict(p)) for s in SCENARIOS for p in manifest.raw["scenarios"][s] if p["target_character"] in test]
    return _limited(pairs, limit)


def variant_manifest(manifest, pairs: list[tuple[str, dict]], targets: dict[str, str], dataset_id: str,
                     dataset_path: str, note: dict) -> dict:
    """A split manifest of ``pairs`` with each target replaced by ``targets[target]`` (the
    identity for the unmodified manifest); the variant characters are test characters with the
    frames, missing clips and topology of the character they come from. The excluded pairs are
    the manifest's excluded pairs onto the targets (renamed the same way), all of them even when
    ``pairs`` is limited."""
    from pipeline.splits import SCENARIOS
    from pipeline.splits.base import pair_sort_key
    from pipeline.splits.validate import manifest_counts

    raw = json.loads(json.dumps(manifest.raw))
    renamed = {t: v for t, v in targets.items() if v != t}
    scenarios = {s: [] for s in SCENARIOS}
    for scenario, pair in pairs:
        pair = dict(pair)
        pair["target_character"] = targets[pair["target_character"]]
        scenarios[scenario].append(pair)
    for s in SCENARIOS:
        scenarios[s].sort(key=pair_sort_key)
    raw["scenarios"] = scenarios
    raw["excluded"] = [dict(e, target_character=targets[e["target_character"]]) for e in raw["excluded"]
                       if e["target_character"] in targets]
    raw["characters"]["test"] = sorted(set(raw["characters"]["test"]) | set(renamed.values()))
    for per in raw["frames"].values():
        for old, new in renamed.items():
            if old in per:
                per[new] = per[old]
    for old, new in renamed.items():
        raw["topology"][new] = raw["topology"][old]
        if old in raw["missing_clips"]:
            raw["missing_clips"][new] = list(raw["missing_clips"][old])
    header = raw["header"]
    header.update(dataset_id=dataset_id, dataset_path=dataset_path, variant=note)
    header["counts"] = manifest_counts(raw)
    return raw


# ---------------------------------------------------------------------------------------------
# The build


def build_variants(dataset: str | os.PathLike, spec: str | os.PathLike, splits: str | os.PathLike,
                   out: str | os.PathLike, *, limit: int | None = None, workers: int = 1,
                   progress: Callable[[str], None] | None = None) -> dict:
    """Write the variant library, dataset and manifests of the module docstring into ``out``.

    ``dataset``: the ingested dataset ``splits`` was built from; ``spec``: the variant spec
    (:func:`load_variant_spec`); ``limit``: at most that many pairs per manifest. Returns the
    summary also written to ``out/variants.json``: the variants, pair and clip counts, the
    manifests and, per character, the largest change of a global position in the rebuilt
    dataset relative to its height (``max_position_error``). Raises :class:`VariantError`
    (a bad spec, no test pairs, a clip whose ground truth moved by more than
    :data:`GROUND_TRUTH_TOLERANCE` of the height)."""
    from pipeline.store.dataset import open_dataset
    from pipeline.store.ingest import ingest
    from pipeline.rig.policy import load_policy

    say = progress or (lambda message: None)
    # ---- inputs: the variants, the manifest's pairs onto the test characters, a fresh OUT
    variants = load_variant_spec(spec)
    manifest, source = _open_inputs(splits, dataset)
    pairs = target_test_pairs(manifest, limit)
    if not pairs:
        raise VariantError(f"{os.fspath(splits)}: no evaluation pairs onto the test characters "
                           f"({', '.join(manifest.characters_test) or 'none'})")
    out = Path(out)
    library, built = out / "library", out / "dataset"
    for folder in (library, built):
        if folder.exists():
            raise VariantError(f"{folder}: already exists; give a new or empty --out (the variant library "
                               "and dataset are built whole)")
    # ---- library: the pairs' clips, each target's also on every variant, as BVH
    needed = _clips_needed(pairs)
    targets = sorted({p["target_character"] for _, p in pairs})
    origin, written = _write_library(source, needed, targets, variants, library, spec, say)
    # ---- dataset: the library ingested, its ground truth checked against the stored clips
    say(f"ingesting {written} clips into {built} (auto policy, native frame rate)")
    ingest([library], built, load_policy("auto"), fps=0, workers=workers)
    rebuilt = open_dataset(built)
    errors = _checked_ground_truth(source, rebuilt, origin, built, say, {v.name: v.world() for v in variants})
    # ---- manifests: unmodified.json and one per variant; the summary
    manifests = _write_manifests(manifest, pairs, targets, variants, rebuilt, built, out, splits, spec)
    summary = {"dataset": str(built), "source_dataset": os.fspath(dataset), "splits": os.fspath(splits),
               "spec": os.fspath(spec), "variants": [asdict(v) for v in variants], "pairs": len(pairs),
               "limit": limit, "clips_written": written, "manifests": manifests,
               "max_position_error": errors}
    (out / "variants.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return summary


def _open_inputs(splits: str | os.PathLike, dataset: str | os.PathLike):
    """(split manifest, source dataset); their errors as :class:`VariantError`."""
    from pipeline.store.dataset import DatasetError, open_dataset
    from pipeline.splits import SplitError, read_manifest

    try:
        return read_manifest(splits), open_dataset(dataset)
    except (SplitError, DatasetError) as error:
        raise VariantError(str(error)) from None


def _clips_needed(pairs: list[tuple[str, dict]]) -> dict[str, set[str]]:
    """Character -> the clips the pairs need of it (as a source or a target)."""
    needed: dict[str, set[str]] = {}
    for _, p in pairs:
        needed.setdefault(p["source_character"], set()).add(p["source_clip"])
        needed.setdefault(p["target_character"], set()).add(p["source_clip"])
    return needed


def _write_library(source, needed: dict[str, set[str]], targets: list[str], variants: list[Variant],
                   library: Path, spec: str | os.PathLike,
                   say: Callable[[str], None]) -> tuple[dict[str, tuple[str, str]], int]:
    """Write ``library/<character>/<clip>.bvh`` for every needed clip, rebuilt from the stored
    skeleton and motion, and each target's also on every variant (``<target>@<variant>``).
    Returns (written character -> (stored character, variant name or ""), clips written)."""
    from pipeline.bvh.write import write_bvh
    from pipeline.store.dataset import DatasetError
    from pipeline.rig.rename import ReposeError

    origin: dict[str, tuple[str, str]] = {}  # written character -> (stored character, variant or "")
    written = 0
    for character in sorted(needed):
        try:
            info = source.character(character)
        except DatasetError as error:
            raise VariantError(str(error)) from None
        outputs = [(character, None)] + [(v.character(character), v) for v in variants if character in targets]
        for clip in source.iter_clips(characters=[character], clips=sorted(needed[character]),
                                      columns=("root_position", "rotation_6d")):
            motion = stored_motion(info.skeleton, clip)
            for name, variant in outputs:
                skeleton, moved = info.skeleton, motion
                if variant is not None:
                    try:
                        skeleton, moved = apply_variant(info.skeleton, motion, variant)
                    except ReposeError as error:
                        raise VariantError(f"{os.fspath(spec)}: variant {variant.name!r} cannot be applied to "
                                           f"{character}: {error}") from None
                (library / name).mkdir(parents=True, exist_ok=True)
                write_bvh(library / name / f"{clip.clip}.bvh", skeleton, moved)
                origin[name] = (character, variant.name if variant else "")
                written += 1
        say(f"{character}: {len(needed[character])} clips x {len(outputs)} rigs written")
    return origin, written


def _checked_ground_truth(source, rebuilt, origin: dict[str, tuple[str, str]], built: Path,
                          say: Callable[[str], None], worlds: dict[str, np.ndarray] | None = None) -> dict[str, float]:
    """:func:`ground_truth_errors`; raises :class:`VariantError` when a character's clips moved
    by more than :data:`GROUND_TRUTH_TOLERANCE` of its height."""
    errors = ground_truth_errors(source, rebuilt, origin, worlds)
    worst = max(errors.values())
    if worst > GROUND_TRUTH_TOLERANCE:
        bad = max(errors, key=errors.get)
        raise VariantError(f"{built}: the rebuilt clips of {bad} moved by {errors[bad]:.2g} of its height "
                           f"(more than {GROUND_TRUTH_TOLERANCE:g}); the ground truth would not be exact")
    say(f"ground truth: largest global-position change {worst:.2g} of the height")
    return errors


def _write_manifests(manifest, pairs: list[tuple[str, dict]], targets: list[str], variants: list[Variant],
                     rebuilt, built: Path, out: Path, splits: str | os.PathLike,
                     spec: str | os.PathLike) -> dict[str, str]:
    """Write ``unmodified.json`` and ``<variant>.json`` (:func:`variant_manifest` on the rebuilt
    dataset ``rebuilt``, at ``built``) into ``out``; returns name -> path."""
    from pipeline.splits import write_manifest

    manifests = {}
    for variant in [None] + variants:
        name = variant.name if variant else "unmodified"
        mapping = {t: (variant.character(t) if variant else t) for t in targets}
        note = {"name": name, "source_manifest": os.fspath(splits), "spec": os.fspath(spec),
                **({"rename": variant.rename, "a_pose": variant.a_pose, "world_rotate": list(variant.world_rotate),
                    "rest": variant.rest, "floor_root": variant.floor_root} if variant else {})}
        raw = variant_manifest(manifest, pairs, mapping, rebuilt.dataset_id, os.fspath(built), note)
        path = out / f"{name}.json"
        write_manifest(raw, path)
        manifests[name] = str(path)
    return manifests


def ground_truth_errors(source, rebuilt, origin: dict[str, tuple[str, str]],
                        worlds: dict[str, np.ndarray] | None = None) -> dict[str, float]:
    """Per rebuilt character: the largest |position - stored position of the clip it came from|
    over its clips, frames and joints (the stored one turned by the variant's world rotation,
    ``worlds``: variant name -> (3, 3)), divided by the original character's height. Raises
    :class:`VariantError` when a character or clip did not make it into ``rebuilt``."""
    errors: dict[str, float] = {}
    stored: dict[str, dict[str, np.ndarray]] = {}
    for name, (character, variant_name) in sorted(origin.items()):
        world = (worlds or {}).get(variant_name)
        if character not in stored:
            stored[character] = {c.clip: c.positions for c in source.iter_clips(characters=[character],
                                                                                 columns=("positions",))}
        height = source.character(character).height
        got = {c.clip: c.positions for c in rebuilt.iter_clips(characters=[name], columns=("positions",))}
        if not got:
            raise VariantError(f"{rebuilt.root}: {name} was not ingested (see its rejects: "
                               f"`palum-batch inspect {rebuilt.root}`)")
        worst = 0.0
        for clip, positions in got.items():
            truth = stored[character][clip]
            if world is not None and not np.array_equal(world, np.eye(3)):
                truth = truth.astype(np.float64) @ world.T
            if positions.shape != truth.shape:
                raise VariantError(f"{rebuilt.root}: {name} {clip!r} has positions of shape {positions.shape}, "
                                   f"{character}'s stored clip {truth.shape}")
            worst = max(worst, float(np.abs(positions.astype(np.float64) - truth).max()) / height)
        errors[name] = worst
    return errors
