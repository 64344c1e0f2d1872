"""Stick-figure renders of clips and retargeting results, side by side (GIF, or MP4 with imageio-ffmpeg).

    render_panels([Panel("source", positions, parents, joint_groups), ...], "anim.gif", fps=30)

Each panel is drawn with Pillow in an orthographic view (``three-quarter``:
35 degrees of yaw from the front, 15 degrees of elevation; or ``side`` /
``front``). The camera follows the panel's root over the floor (a grid that
scrolls as the character travels), so walking clips stay in frame; all panels
share one scale, so characters of different sizes look different sizes (unless
one is over 3x taller than another: rigs in other units, each then fills its
own panel).
Joints and bones are coloured by body part (:data:`GROUP_COLOURS`, in
``GROUP_NAMES`` order; a bone takes its child joint's colour). Frames are
palette images drawn directly, so 100 frames x 3 panels take well under a
second.

Addresses (``palum-batch render``; see :func:`parse_address`)::

    DATASET::CHARACTER::CLIP                   a clip of an ingested dataset
    RESULTS::TARGET::SOURCE_CHARACTER::CLIP    a retargeting results row (source, result, ground truth)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from pipeline.store.dataset import Dataset, DatasetError, open_dataset
from pipeline.rig.groups import GROUP_COLOURS, joint_group_ids
from pipeline.rig.joint_words import GROUP_NAMES
from pipeline.store.results import is_results_folder, read_result_rows, read_targets, recorded_dataset
from pipeline.rig.character import Rig

from palum.evaluate.metrics import clip_positions

if TYPE_CHECKING:
    import pandas as pd

from palum.evaluate.options import ADDRESS_HELP, VIEWS
from pipeline.store.atomic import atomic_path

__all__ = ["GROUP_COLOURS", "Panel", "RenderError", "Address", "joint_group_ids", "character_panel",
           "project", "render_frames", "render_panels", "parse_address", "address_panels", "render_addresses",
           "render_examples"]



# Palette indices.
_BG, _GRID, _FLOOR, _TEXT, _OUTLINE = 0, 1, 2, 3, 4
_GROUP0 = 5
_PALETTE = [(255, 255, 255), (225, 225, 225), (160, 160, 160), (20, 20, 20), (40, 40, 40)] + [
    GROUP_COLOURS[g] for g in GROUP_NAMES]


class RenderError(ValueError):
    """Bad render input: an address that does not resolve, an unsupported output format."""


@dataclass
class Panel:
    """One stick figure: ``positions`` (F, J, 3) global joint positions, ``parents`` (J,),
    ``joint_groups`` (J,) index into GROUP_NAMES."""

    title: str
    positions: np.ndarray
    parents: np.ndarray
    joint_groups: np.ndarray

    def __post_init__(self) -> None:
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.joint_groups = np.asarray(self.joint_groups, dtype=np.int64)
        if self.positions.ndim != 3 or self.positions.shape[2] != 3:
            raise RenderError(f"panel {self.title!r}: positions must be (frames, joints, 3), "
                              f"got {self.positions.shape}")
        j = self.positions.shape[1]
        if self.parents.shape != (j,) or self.joint_groups.shape != (j,):
            raise RenderError(f"panel {self.title!r}: {j} joints but parents {self.parents.shape} and "
                              f"joint_groups {self.joint_groups.shape}")
        if self.positions.shape[0] == 0:
            raise RenderError(f"panel {self.title!r}: no frames")


def character_panel(title: str, positions: np.ndarray, rig: Rig) -> Panel:
    return Panel(title, positions, rig.skeleton.parents, joint_group_ids(rig.groups, rig.skeleton.num_joints))


# ----------------------------------------------------------------------------
# Drawing


def _camera(view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        yaw, elev = VIEWS[view]
    except KeyError:
        raise RenderError(f"view must be one of {', '.join(VIEWS)}, got {view!r}") from None
    t, p = np.deg2rad(yaw), np.deg2rad(elev)
    right = np.array([np.cos(t), 0.0, -np.sin(t)])
    up = np.array([-np.sin(t) * np.sin(p), np.cos(p), -np.cos(t) * np.sin(p)])
    toward = np.array([np.sin(t) * np.cos(p), np.sin(p), np.cos(t) * np.cos(p)])
    return right, up, toward


def _to_y_up(points: np.ndarray, up_axis: int) -> np.ndarray:
    """Reorder axes so the vertical one is Y (right-handed for up_axis = 2: Z-up -> Y-up)."""
    if up_axis == 1:
        return points
    if up_axis == 2:
        return np.stack([points[..., 0], points[..., 2], -points[..., 1]], axis=-1)
    if up_axis == 0:
        return np.stack([points[..., 1], points[..., 0], -points[..., 2]], axis=-1)
    raise RenderError(f"up_axis must be 0, 1 or 2, got {up_axis}")


def project(points: np.ndarray, view: str = "three-quarter") -> tuple[np.ndarray, np.ndarray]:
    """Orthographic projection of Y-up points (..., 3) -> (screen x right, screen y up) (..., 2), depth (...)."""
    right, up, toward = _camera(view)
    return np.stack([points @ right, points @ up], axis=-1), points @ toward


def _nice_step(extent: float) -> float:
    raw = max(extent, 1e-9) / 4.0
    power = 10 ** np.floor(np.log10(raw))
    for m in (1, 2, 5, 10):
        if raw <= m * power:
            return float(m * power)
    return float(10 * power)


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def render_frames(panels: Sequence[Panel], *, max_frames: int | None = None, panel_size: tuple[int, int] = (300, 340),
                  view: str = "three-quarter", up_axis: int = 1, fps: float | None = None) -> list[Image.Image]:
    """The frames (palette images) of ``panels`` side by side; panels shorter than the longest hold
    their last pose."""
    if not panels:
        raise RenderError("nothing to render: no panels")
    width, height = panel_size
    header, footer = 22, 18
    frames = max(p.positions.shape[0] for p in panels)
    if max_frames is not None:
        frames = min(frames, max(1, int(max_frames)))
    pts = [_to_y_up(p.positions, up_axis) for p in panels]
    floors = [float(p[..., 1].min()) for p in pts]
    statures = [max(float(p[..., 1].max()) - f, 1e-6) for p, f in zip(pts, floors)]
    # One scale for all panels, so sizes compare; but rigs in other units (CMU's inches beside
    # Mixamo's centimetres) each fill their own panel.
    if max(statures) > 3 * min(statures):
        panel_statures = statures
    else:
        panel_statures = [max(statures)] * len(panels)
    body_h = height - header - footer
    title_font, small_font = _font(13), _font(11)
    palette = [c for rgb in _PALETTE for c in rgb]
    images = []
    for f in range(frames):
        img = Image.new("P", (width * len(panels), height), _BG)
        img.putpalette(palette)
        for k, (panel, p, floor, stature) in enumerate(zip(panels, pts, floors, panel_statures)):
            scale, step, reach = 0.72 * body_h / stature, _nice_step(stature), 0.6 * stature
            sub = Image.new("P", (width, height), _BG)   # drawn apart, so nothing spills into a neighbour
            sub.putpalette(palette)
            draw = ImageDraw.Draw(sub)
            frame = p[min(f, p.shape[0] - 1)]
            centre = np.array([frame[0, 0], floor, frame[0, 2]])
            origin = np.array([width / 2.0, header + 0.82 * body_h])

            def to_px(world: np.ndarray) -> np.ndarray:
                xy, _ = project(world - centre, view)
                return np.stack([origin[0] + scale * xy[..., 0], origin[1] - scale * xy[..., 1]], axis=-1)

            # Floor grid around the root, in world coordinates (it scrolls as the character moves).
            lo_x, hi_x = centre[0] - reach, centre[0] + reach
            lo_z, hi_z = centre[2] - reach, centre[2] + reach
            for gx in np.arange(np.ceil(lo_x / step) * step, hi_x + 1e-9, step):
                a, b = to_px(np.array([[gx, floor, lo_z], [gx, floor, hi_z]]))
                draw.line([tuple(a), tuple(b)], fill=_GRID, width=1)
            for gz in np.arange(np.ceil(lo_z / step) * step, hi_z + 1e-9, step):
                a, b = to_px(np.array([[lo_x, floor, gz], [hi_x, floor, gz]]))
                draw.line([tuple(a), tuple(b)], fill=_GRID, width=1)
            corners = to_px(np.array([[lo_x, floor, lo_z], [hi_x, floor, lo_z], [hi_x, floor, hi_z],
                                      [lo_x, floor, hi_z], [lo_x, floor, lo_z]]))
            draw.line([tuple(c) for c in corners], fill=_FLOOR, width=1)

            px = to_px(frame)
            _, depth = project(frame - centre, view)
            bones = [j for j in range(1, len(panel.parents)) if panel.parents[j] >= 0]
            for j in sorted(bones, key=lambda j: depth[j] + depth[panel.parents[j]]):
                a, b = px[panel.parents[j]], px[j]
                draw.line([tuple(a), tuple(b)], fill=_GROUP0 + int(panel.joint_groups[j]) % 6, width=3)
            r = 3
            for j in np.argsort(depth):
                cx, cy = px[j]
                draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=_GROUP0 + int(panel.joint_groups[j]) % 6,
                             outline=_OUTLINE)
            draw.rectangle([0, 0, width, header - 2], fill=_BG)
            draw.text((6, 4), panel.title, fill=_TEXT, font=title_font)
            if k:
                draw.line([(0, 0), (0, height)], fill=_FLOOR, width=1)
            img.paste(sub, (k * width, 0))
        draw = ImageDraw.Draw(img)
        draw.rectangle([0, height - footer, width * len(panels), height], fill=_BG)
        counter = f"frame {f + 1}/{frames}" + (f"   {fps:.4g} fps" if fps else "")
        draw.text((6, height - footer + 2), counter, fill=_TEXT, font=small_font)
        legend_x = width * len(panels) - 6
        for g in reversed(range(len(GROUP_NAMES))):
            label = GROUP_NAMES[g].replace("_", " ")
            w = draw.textlength(label, font=small_font)
            legend_x -= w
            draw.text((legend_x, height - footer + 2), label, fill=_GROUP0 + g, font=small_font)
            legend_x -= 10
        images.append(img)
    return images


def render_panels(panels: Sequence[Panel], out_path: str | os.PathLike, fps: float = 30.0, *,
                  max_frames: int | None = None, panel_size: tuple[int, int] = (300, 340),
                  view: str = "three-quarter", up_axis: int = 1) -> Path:
    """Write ``panels`` side by side as an animated GIF (or MP4 when imageio-ffmpeg is installed).

    One output frame per input frame (up to ``max_frames``); returns the path written."""
    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise RenderError(f"{out_path}: unsupported output format {suffix or '(none)'!r}; use .gif or .mp4")
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise RenderError(f"{out_path}: writing .mp4 needs the imageio-ffmpeg package "
                              "(pip install imageio-ffmpeg); or write a .gif") from None
    if not fps or fps <= 0:
        raise RenderError(f"fps must be positive, got {fps}")
    images = render_frames(panels, max_frames=max_frames, panel_size=panel_size, view=view, up_axis=up_axis,
                           fps=fps)
    with atomic_path(out_path, keep_suffix=True) as tmp:  # Pillow and ffmpeg pick the format by the suffix
        if suffix == ".gif":
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                           duration=max(20, int(round(1000.0 / fps))), loop=0, optimize=False, disposal=1)
        else:
            import imageio_ffmpeg

            w, h = images[0].size
            even = (w + w % 2, h + h % 2)
            writer = imageio_ffmpeg.write_frames(os.fspath(tmp), even, fps=float(fps), macro_block_size=1)
            writer.send(None)
            for im in images:
                rgb = im.convert("RGB")
                if rgb.size != even:
                    canvas = Image.new("RGB", even, _PALETTE[_BG])
                    canvas.paste(rgb, (0, 0))
                    rgb = canvas
                writer.send(rgb.tobytes())
            writer.close()
    return out_path


# ----------------------------------------------------------------------------
# Addresses


@dataclass(frozen=True)
class Address:
    kind: str            # "dataset" or "results"
    root: Path
    clip: str
    character: str = ""  # dataset: the clip's character
    target: str = ""     # results: the target character
    source: str = ""     # results: the source character




def _is_dataset(root: Path) -> bool:
    return (root / "skeletons.parquet").is_file() or ((root / "manifest.json").is_file() and (root / "clips").is_dir())


def parse_address(text: str) -> Address:
    """Parse ``DATASET::CHARACTER::CLIP`` or ``RESULTS::TARGET::SOURCE_CHARACTER::CLIP``."""
    if "::" not in text:
        raise RenderError(f"{text!r}: not an address; expected {ADDRESS_HELP}")
    root_text, rest = text.split("::", 1)
    root = Path(root_text)
    if not root.is_dir():
        raise RenderError(f"{text!r}: directory {root_text!r} not found")
    if is_results_folder(root):
        parts = rest.split("::", 2)
        if len(parts) != 3 or not all(parts):
            raise RenderError(f"{text!r}: {root_text} is a results directory; address a row as "
                              "RESULTS::TARGET::SOURCE_CHARACTER::CLIP")
        return Address("results", root, clip=parts[2], target=parts[0], source=parts[1])
    if _is_dataset(root):
        parts = rest.split("::", 1)
        if len(parts) != 2 or not all(parts):
            raise RenderError(f"{text!r}: {root_text} is a dataset; address a clip as DATASET::CHARACTER::CLIP")
        return Address("dataset", root, clip=parts[1], character=parts[0])
    raise RenderError(f"{text!r}: {root_text} is neither a dataset (no {root / 'skeletons.parquet'}) nor a "
                      f"results directory (no {root / 'parts'})")


def _target_rig(root: Path, target: str, dataset) -> tuple[np.ndarray, np.ndarray, object]:
    """(parents, joint_groups, skeleton) of a results target: RESULTS/targets.parquet, else the dataset."""
    rig = next((Rig.from_row(row) for row in read_targets(root) or [] if row.get("character") == target), None)
    if rig is None and dataset is not None:
        rig = dataset.character(target)
    if rig is not None:
        return rig.skeleton.parents, joint_group_ids(rig.groups, rig.skeleton.num_joints), rig.skeleton
    raise RenderError(f"{root}: no targets.parquet row for {target!r} and no dataset to look it up in")


def address_panels(address: Address | str, *, dataset: str | os.PathLike | None = None,
                   full: bool = True) -> tuple[list[Panel], float]:
    """Panels and fps for an address. A results row gives [source, result, ground truth] when ``full``
    (source and ground truth come from the dataset the results record, or ``dataset``; ground truth
    only when the target has the clip with the same frame count), else only the result."""
    if isinstance(address, str):
        address = parse_address(address)
    if address.kind == "dataset":
        ds = open_dataset(address.root)
        try:
            info = ds.character(address.character)
            clip = ds.load_clip(address.character, address.clip)
        except DatasetError as exc:
            raise RenderError(str(exc)) from None
        return [character_panel(f"{address.character}: {address.clip}", clip.positions, info)], float(clip.fps)

    key = (address.source, address.clip, address.target)
    rows = read_result_rows(address.root, [key], columns=("positions", "root_position", "rotation_6d"))
    row = rows.get(key)
    if row is None:
        raise RenderError(f"{address.root}: no results row for target {address.target!r}, source "
                          f"{address.source!r}, clip {address.clip!r}")
    if row["status"] != "ok":
        raise RenderError(f"{address.root}: the row {address.source} -> {address.target} {address.clip!r} "
                          f"failed: {row['error']}")
    ds_path = Path(dataset) if dataset is not None else recorded_dataset(address.root)
    ds = None
    if ds_path is not None and (ds_path / "manifest.json").is_file():
        ds = open_dataset(ds_path)
    elif dataset is not None:
        raise RenderError(f"{dataset}: dataset not found (no manifest.json)")
    parents, groups, skel = _target_rig(address.root, address.target, ds)
    frames = int(row["frames"])
    if row["positions"].size:
        positions = row["positions"].reshape(frames, -1, 3)
    else:
        positions = clip_positions(skel, row["root_position"].reshape(frames, 3),
                                 row["rotation_6d"].reshape(frames, -1, 6))
    fps = float(row.get("fps") or 30.0)
    method = row.get("method") or "result"
    result = Panel(f"{method}: {address.source} -> {address.target}", positions, parents, groups)
    if not full:
        return [result], fps
    panels = []
    if ds is not None:
        try:
            src_info = ds.character(address.source)
            src = ds.load_clip(address.source, address.clip)
            panels.append(character_panel(f"source: {address.source}", src.positions, src_info))
        except DatasetError:
            pass
    panels.append(result)
    if ds is not None:
        try:
            gt = ds.load_clip(address.target, address.clip)
            if gt.positions.shape == positions.shape:
                panels.append(Panel(f"ground truth: {address.target}", gt.positions, parents, groups))
        except DatasetError:
            pass
    return panels, fps


def render_addresses(address: str, vs: Sequence[str] = (), out: str | os.PathLike = "anim.gif", *,
                     fps: float | None = None, max_frames: int | None = None,
                     dataset: str | os.PathLike | None = None, view: str = "three-quarter",
                     up_axis: int = 1) -> tuple[Path, list[Panel]]:
    """Render an address (all its panels) next to each ``vs`` address (a results row adds only its
    result panel, a dataset clip its clip)."""
    panels, clip_fps = address_panels(address, dataset=dataset)
    for other in vs:
        more, _ = address_panels(other, dataset=dataset, full=False)
        panels.extend(more)
    path = render_panels(panels, out, fps=fps or clip_fps, max_frames=max_frames, view=view, up_axis=up_axis)
    return path, panels


def render_examples(out: Path, scores: pd.DataFrame, dataset: Dataset, methods: Sequence[str], n: int,
                    max_frames: int | None) -> list[tuple[str, Path, dict]]:
    """The evaluation report's GIFs: the worst and best clips of the first method in ``scores``
    (palum.evaluate.run's per-pair scores; alternating worst, best, 2nd worst, ...), each
    ``OUT/<worst|best>-<rank>.gif`` with panels source, each method's result (from
    ``OUT/results-<method>``), ground truth. Returns (label, path, metadata) per file."""
    primary = methods[0]
    ok = scores[(scores["status"] == "ok") & (scores["method"] == primary)]
    if ok.empty:
        return []
    ordered = ok.sort_values(["error", "target_character", "clip", "source_character"], kind="stable")
    picks: list[tuple[str, pd.Series]] = []
    worst_rows = list(ordered.iloc[::-1].itertuples(index=False))
    best_rows = list(ordered.itertuples(index=False))
    used = set()
    for i in range(n):
        rank = i // 2
        rows, label = (worst_rows, "worst") if i % 2 == 0 else (best_rows, "best")
        if rank >= len(rows):
            continue
        r = rows[rank]
        key = (r.source_character, r.clip, r.target_character)
        if key in used:
            continue
        used.add(key)
        picks.append((f"{label}-{rank + 1}", r))
    files = []
    for label, r in picks:
        key = (r.source_character, r.clip, r.target_character)
        src_info = dataset.character(r.source_character)
        tgt_info = dataset.character(r.target_character)
        src_clip = dataset.load_clip(r.source_character, r.clip)
        gt_clip = dataset.load_clip(r.target_character, r.clip)
        panels = [character_panel(f"source: {r.source_character}", src_clip.positions, src_info)]
        for m in methods:
            rows = read_result_rows(out / f"results-{m}", [key], method=m)
            row = rows.get(key)
            if row is None or row["status"] != "ok" or row["positions"].size != gt_clip.positions.size:
                continue
            panels.append(character_panel(f"{m}: {r.source_character} -> {r.target_character}",
                                          row["positions"].reshape(gt_clip.positions.shape), tgt_info))
        panels.append(character_panel(f"ground truth: {r.target_character}", gt_clip.positions, tgt_info))
        path = out / f"{label}.gif"
        render_panels(panels, path, fps=float(gt_clip.fps), max_frames=max_frames)
        files.append((label, path, {"label": label, "method": primary, "source_character": r.source_character,
                                    "target_character": r.target_character, "clip": r.clip,
                                    "error": float(r.error)}))
    return files
