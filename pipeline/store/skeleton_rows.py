"""The skeleton rows of ingested files (``skeletons.parquet``, :data:`pipeline.store.shards.SKELETON_SCHEMA`):
a file's own rig, a rig whose rest pose is no pose (its bind pose and root height taken from the
file's frames, :mod:`pipeline.rig.bind`) and a SAN-split variant."""

from __future__ import annotations

from pipeline.rig.character import Rig
from pipeline.rig.skeleton import Skeleton
from pipeline.rig.world import BodyFrameError


def skeleton_row(character, variant, base, source_path, sha, kept_skel: Skeleton, kept_index, original: Skeleton,
                 groups, motion=None, root_height: float | None = None, positions=None,
                 bind_frame: int | None = None) -> dict:
    """One skeletons.parquet row: the :meth:`pipeline.rig.character.Rig.row` of the rig these make (the kept
    skeleton, its ``kept_index`` into the original one, the groups, where it was read from);
    ``motion``, the kept joints' motion, gives a rig whose rest pose is no pose its bind pose and so
    its root height (pipeline.rig.bind)."""
    return Rig.from_skeletons(character, kept_skel, kept_index, original, groups, variant=variant,
                              base_character=base, source_path=source_path, source_sha256=sha,
                              motion=motion, root_height=root_height, positions=positions,
                              bind_frame=bind_frame).row()


def bound_row(plan, character: str, path: str, sha: str, skeleton: Skeleton, motion, positions,
              bound_rows: dict | None, bind_frame: int | None = None,
              kept_skel: Skeleton | None = None) -> tuple[dict, str | None]:
    """(the skeleton row, why no bind pose could be taken or None) of a file whose rig takes its bind
    pose from the frames (:mod:`pipeline.rig.bind`: its rest pose is no pose, or ``bind_frame`` is given).
    Only the row of a character's first file counts (the driver keeps it; later files' rows are
    checked on their offsets alone), so within one run's ``bound_rows`` (a chunk's, or the serial
    run's) the bind is taken once per rig and character and later files get that row with their own
    path and hash. A file in which the body never stands gets a NaN root height and the reason.
    ``kept_skel``: the file's kept skeleton (default the plan's; a file's own offsets below still,
    turned removed joints, pipeline.rig.policy.still_turns)."""
    kept_skel = plan.kept_skel if kept_skel is None else kept_skel
    # a file's own offsets (still turns) make its own row: the driver then checks them against the first file's
    key = (id(plan), character, None if kept_skel is plan.kept_skel else kept_skel.offsets.tobytes())
    known = bound_rows.get(key) if bound_rows is not None else None
    if known is not None and known[0] is plan:
        return {**{k: list(v) if isinstance(v, list) else v for k, v in known[1].items()},
                "source_path": path, "source_sha256": sha}, None
    try:
        row = skeleton_row(character, "", "", path, sha, kept_skel, plan.kept_index, skeleton, plan.groups,
                           motion=motion, positions=positions, bind_frame=bind_frame)
    except BodyFrameError as error:  # the body never stands here: another file must define the rig
        return skeleton_row(character, "", "", path, sha, kept_skel, plan.kept_index, skeleton, plan.groups,
                            root_height=float("nan")), str(error)
    if bound_rows is not None:
        bound_rows[key] = (plan, row)
    return {k: list(v) if isinstance(v, list) else v for k, v in row.items()}, None


def split_row(name: str, base: str, path: str, sha: str, skeleton: Skeleton, motion, groups, bound: bool,
              bind_frame: int | None) -> dict:
    """The skeleton row of a SAN-split variant ``name`` of ``base``; ``bound``: the rig takes a bind
    pose from the frames as its base rig does (a NaN root height where the body never stands, as there)."""
    if not bound:
        return skeleton_row(name, "san_split", base, path, sha, skeleton, range(skeleton.num_joints), skeleton, groups)
    try:
        return skeleton_row(name, "san_split", base, path, sha, skeleton, range(skeleton.num_joints), skeleton,
                            groups, motion=motion, bind_frame=bind_frame)
    except BodyFrameError:
        return skeleton_row(name, "san_split", base, path, sha, skeleton, range(skeleton.num_joints), skeleton,
                            groups, root_height=float("nan"))
