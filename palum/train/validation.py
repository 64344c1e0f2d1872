"""The metric while training: the evaluation's error on the manifest's validation pairs.

Validation pairs (``SplitManifest.validation_pairs``, pipeline/splits/) retarget held-out
seen motions among training characters: no test character and no test motion is
read, so choosing a checkpoint by them never looks at a test cell. Scoring runs the
production inference path (palum/retarget/infer.py: sliding windows, fixed decoder noise) and
the evaluation's own error (palum/evaluate/run.py ``clip_error``: squared position error
in units of the target's SAN height), averaged as the report averages: per clip ->
per character pair -> per kind (intra / cross); ``mean`` is the mean of the kinds.

The collapse check (:func:`representation_spread`) is here too: it says whether the
encoder's H carries the motion or only the frame index (docs/TRAINING.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch

from pipeline.store.dataset import open_dataset
from pipeline.splits import SplitManifest, SplitPair

from palum.train.data import CharacterBank
from palum.retarget.foot_lock import FootLockOptions, lock_retargeted_feet
from palum.retarget.infer import RetargetJob, retarget_clips
from palum.model.kinematics import motion_features
from palum.evaluate.metrics import clip_error, clip_positions, foot_joints, foot_sliding
from palum.model.network import PalumModel


@dataclass
class _ValidationPair:
    source: str
    target: str
    clip: str
    kind: str


def select_pairs(pairs: Sequence[SplitPair | Mapping], limit: int | None) -> list[SplitPair | Mapping]:
    """At most ``limit`` pairs, spread evenly over the list (which the manifest sorts by
    target, clip, source), alternating kinds so both intra and cross stay represented.
    A pair is a :class:`SplitPair` or a mapping with a ``"kind"``."""
    if limit is None or limit >= len(pairs):
        return list(pairs)
    by_kind: dict[str, list[SplitPair | Mapping]] = {}
    for p in pairs:
        by_kind.setdefault(p["kind"] if isinstance(p, Mapping) else p.kind, []).append(p)
    chosen: list[SplitPair | Mapping] = []
    share = max(1, limit // max(1, len(by_kind)))
    for kind in sorted(by_kind):
        group = by_kind[kind]
        step = max(1, len(group) // share)
        chosen.extend(group[::step][:share])
    return chosen


class Validator:
    """Scores a model on (a fixed subset of) the validation pairs; holds their data in memory."""

    def __init__(self, dataset_dir: str | Path, manifest: SplitManifest | Mapping, bank: CharacterBank,
                 max_pairs: int | None = 48, batch_size: int = 64, foot_lock: bool | FootLockOptions = False,
                 target_rigs: Mapping[str, tuple] | None = None, t_pose: bool = False):
        manifest = SplitManifest.of(manifest)  # validated: its validation pairs use training characters only
        candidates = manifest.validation_pairs
        if not candidates:
            raise ValueError("the split manifest has no validation pairs (add [validation_motions] to the spec "
                             "and rebuild it with `palum-batch splits`)")
        self.pairs = [_ValidationPair(p.source_character, p.target_character, p.clip, p.kind)
                      for p in select_pairs(candidates, max_pairs)]
        self.bank = bank
        self.batch_size = batch_size
        # the model's output gets palum.retarget.foot_lock, as `evaluate` does by default: True (its default
        # palum.retarget.foot_lock.FootLockOptions) or the FootLockOptions to use
        self.foot_lock = foot_lock
        # character -> (SkeletonInput, Skeleton) it is retargeted onto instead of its own rig: the same
        # character renamed / re-posed exactly (pipeline.rig.repose), so its clips stay the ground truth
        self.target_rigs = dict(target_rigs or {})
        self.t_pose = t_pose  # the model sees every rig in a T-pose (palum.model.rest_pose), as `evaluate` does
        dataset = open_dataset(dataset_dir)
        self.info = {c: dataset.character(c) for c in {x for p in self.pairs for x in (p.source, p.target)}}
        needed = {(p.source, p.clip) for p in self.pairs} | {(p.target, p.clip) for p in self.pairs}
        self.clips = {}
        for clip in dataset.iter_clips(sorted({c for c, _ in needed}), sorted({k for _, k in needed}),
                                       columns=["root_position", "rotation_6d", "positions"]):
            if (clip.character, clip.clip) in needed:
                self.clips[(clip.character, clip.clip)] = clip
        missing = sorted(needed - set(self.clips))
        if missing:
            raise ValueError(f"{dataset_dir}: validation clips missing from the dataset: {missing[:5]}")

    def predicted_positions(self, model: PalumModel | None, device: torch.device | str = "cpu") -> list[np.ndarray]:
        """(F, J_B, 3) FK positions of each pair's retargeted clip, in ``self.pairs`` order; ``model``
        None is the copy-rotation baseline (palum/retarget/baselines.py), never foot-locked."""
        def target_of(p):  # (model input, FK skeleton, rest root height) of the pair's target
            if p.target in self.target_rigs:
                rig_input, rig = self.target_rigs[p.target]
                return rig_input, rig, rig_input.root_height
            return self.bank.inputs.get(p.target), self.info[p.target].skeleton, self.info[p.target].root_height

        targets = [target_of(p) for p in self.pairs]
        if model is None:
            from palum.retarget.baselines import copy_rotation_retarget
            from pipeline.rig.character import floor_root_height

            outputs = []
            for p, (_, rig, root_height) in zip(self.pairs, targets):  # the root path scaled by floor heights
                source, clip = self.info[p.source], self.clips[(p.source, p.clip)]
                outputs.append(copy_rotation_retarget(source.skeleton, rig, clip.root_position, clip.rotation_6d,
                                                      floor_root_height(source.skeleton, source.root_height),
                                                      floor_root_height(rig, root_height)))
        else:
            from palum.model.rest_pose import TPosed, t_posed

            def posed(skeleton, skeleton_input):
                return t_posed(skeleton, skeleton_input) if self.t_pose else TPosed(skeleton_input)

            jobs, target_poses = [], []
            for p, (rig_input, rig, _) in zip(self.pairs, targets):
                clip = self.clips[(p.source, p.clip)]
                source_pose = posed(self.info[p.source].skeleton, self.bank.inputs[p.source])
                target_poses.append(posed(rig, rig_input))
                jobs.append(RetargetJob(source_pose.input, target_poses[-1].input, clip.root_position,
                                        source_pose.to_model(clip.rotation_6d)))
            was_training = model.training
            try:
                results = retarget_clips(model, jobs, batch_size=self.batch_size, device=device)
            finally:
                model.train(was_training)
            outputs = [(r.root_position, pose.from_model(r.rotation_6d)) for r, pose in zip(results, target_poses)]
            if self.foot_lock:
                options = self.foot_lock if isinstance(self.foot_lock, FootLockOptions) else FootLockOptions()
                for n, (p, (root, rot), (_, rig, _)) in enumerate(zip(self.pairs, outputs, targets)):
                    source, clip = self.info[p.source], self.clips[(p.source, p.clip)]
                    outputs[n] = (root, lock_retargeted_feet(source.skeleton, source.groups, source.height,
                                                             clip.positions, clip.fps, rig,
                                                             self.info[p.target].groups, root, rot, options))
        return [clip_positions(rig, root, rot) for (root, rot), (_, rig, _) in zip(outputs, targets)]

    def clip_errors(self, model: PalumModel | None, device: torch.device | str = "cpu") -> list[float]:
        """One evaluation error per pair, in ``self.pairs`` order (``model`` None: copy)."""
        return self._clip_errors(self.predicted_positions(model, device))

    def copy_clip_errors(self) -> list[float]:
        """The copy-rotation baseline's error per pair, in ``self.pairs`` order."""
        return self.clip_errors(None)

    def foot_sliding(self, model: PalumModel | None, device: torch.device | str = "cpu") -> dict[str, float]:
        """``{"val_sliding", "val_gt_sliding"}``: the evaluation's foot sliding (palum/evaluate/metrics.py, target
        heights per second) of the prediction and of the ground truth itself, mean over the pairs whose
        ground truth has a foot contact (``model`` None: copy)."""
        return self._sliding(self.predicted_positions(model, device))

    def score(self, model: PalumModel | None, device: torch.device | str = "cpu") -> dict[str, float]:
        """``{"val_intra", "val_cross", "val_mean"}``: the report's averaging order (clip -> character
        pair -> kind); NaN for a kind without pairs; ``val_mean`` is the mean of the non-empty kinds.
        ``model`` None scores the copy-rotation baseline on the same pairs."""
        return self._errors(self.clip_errors(model, device))

    def score_with_sliding(self, model: PalumModel | None, device: torch.device | str = "cpu") -> dict[str, float]:
        """:meth:`score` and :meth:`foot_sliding` together, from one retargeting pass."""
        predicted = self.predicted_positions(model, device)
        return {**self._errors(self._clip_errors(predicted)), **self._sliding(predicted)}

    def _clip_errors(self, predicted: Sequence[np.ndarray]) -> list[float]:
        return [clip_error(positions, self.clips[(p.target, p.clip)].positions, self.info[p.target].height)
                for p, positions in zip(self.pairs, predicted)]

    def _errors(self, errors: Sequence[float]) -> dict[str, float]:
        per_pair: dict[tuple[str, str, str], list[float]] = {}
        for p, e in zip(self.pairs, errors):
            per_pair.setdefault((p.kind, p.source, p.target), []).append(e)
        out = {}
        for kind in ("intra", "cross"):
            values = [float(np.mean(v)) for (k, _, _), v in per_pair.items() if k == kind]
            out[f"val_{kind}"] = float(np.mean(values)) if values else math.nan
        present = [out[k] for k in ("val_intra", "val_cross") if not math.isnan(out[k])]
        out["val_mean"] = float(np.mean(present)) if present else math.nan
        return out

    def _sliding(self, predicted: Sequence[np.ndarray]) -> dict[str, float]:
        predicted_sliding, truth_sliding = [], []
        for p, positions in zip(self.pairs, predicted):
            info, truth = self.info[p.target], self.clips[(p.target, p.clip)]
            feet = foot_joints(info.skeleton.names, info.skeleton.parents, info.groups)
            slide, gt_slide, contacts = foot_sliding(positions, truth.positions, feet, truth.fps, info.height)
            if contacts:
                predicted_sliding.append(slide)
                truth_sliding.append(gt_slide)
        return {"val_sliding": float(np.mean(predicted_sliding)) if predicted_sliding else math.nan,
                "val_gt_sliding": float(np.mean(truth_sliding)) if truth_sliding else math.nan}


@torch.no_grad()
def representation_spread(model: PalumModel, root_pos: torch.Tensor, rot6d: torch.Tensor, skeleton,
                          seed: int = 0) -> dict[str, float]:
    """How much of the motion the encoder's H carries (the collapse check).

    Give a batch of windows of *different* clips on one skeleton: root_pos (b, t, 3) BVH
    units, rot6d (b, t, j, 6), ``skeleton`` a SkeletonBatch of b copies. Returns

    - ``h_across_clips``: std of H over the batch at the same frame and token, averaged;
    - ``h_across_frames``: std of H over frames within a clip, averaged;
    - ``output_std_across_clips`` / ``input_std_across_clips``: the same spread of the
      decoder's 6D rotations (retargeting onto the source skeleton) and of the input's;
    - ``output_change_when_shuffled``: mean absolute change of the decoded rotations when
      H is permuted across the batch (0 = the decoder ignores which clip it was given).

    A collapsed encoder has h_across_clips far below h_across_frames and an output that
    does not change when H is shuffled; a healthy one is at least comparable.
    """
    was_training = model.training
    model.eval()
    try:
        H, context = model.encoder.encode(motion_features(root_pos, rot6d, skeleton), skeleton)  # (b, t, M, d)
        generator = torch.Generator(device="cpu").manual_seed(seed)
        noise = torch.rand(1, H.shape[1], skeleton.max_joints, 12, generator=generator).expand(
            H.shape[0], -1, -1, -1).to(H.device)
        _, rot = model.decoder(H, skeleton, noise=noise, source=context)
        shift = torch.roll(torch.arange(H.shape[0]), 1)
        _, rot_shuffled = model.decoder(H[shift], skeleton, noise=noise, source=context.select(shift))
    finally:
        model.train(was_training)
    mask = skeleton.joint_mask[:, None, :, None]
    return {
        "h_across_clips": float(H.std(dim=0).mean()),
        "h_across_frames": float(H.std(dim=1).mean()),
        "output_std_across_clips": float(rot.std(dim=0)[mask[0].expand_as(rot[0])].mean()),
        "input_std_across_clips": float(rot6d.std(dim=0)[mask[0].expand_as(rot6d[0])].mean()),
        "output_change_when_shuffled": float((rot - rot_shuffled).abs()[mask.expand_as(rot)].mean()),
    }


#: H's spread across clips over its spread across frames below which an encoder is collapsed (it
#: carries the frame index, not the motion: docs/TRAINING.md; the collapsed first model 0.1-0.2,
#: healthy ones about 1).
COLLAPSE_RATIO = 0.5


def collapse_check(model: PalumModel, dataset_dir: str | Path, bank: CharacterBank, character: str,
                   clips: Sequence[str] | None = None, count: int = 16, window: int | None = None,
                   starts: Sequence[int] | None = None) -> dict[str, float]:
    """:func:`representation_spread` on ``window`` frames of ``count`` different clips of ``character``
    (its clips in name order when ``clips`` is None), from frame 0 or from ``starts[i]`` for the
    i-th clip read, with ``clips`` (how many were read), ``h_ratio`` (across clips over across
    frames) and the verdict ``collapsed`` (``h_ratio`` < :data:`COLLAPSE_RATIO`). ``bank`` must hold
    the character."""
    from palum.train.data import pad_frames, relative_root
    from palum.model.skeleton_batch import SkeletonBatch

    window = window or model.config.window
    dataset = open_dataset(dataset_dir)
    names = sorted(clips) if clips is not None else None
    roots, rots, used = [], [], []
    for clip in dataset.iter_clips([character], names, columns=["root_position", "rotation_6d"]):
        first = int(starts[len(used)]) if starts is not None else 0
        first = max(0, min(first, clip.frames - window))
        roots.append(relative_root(pad_frames(clip.root_position[first:first + window], window)))
        rots.append(pad_frames(clip.rotation_6d[first:first + window], window))
        used.append(clip.clip)
        if len(used) == count:
            break
    if len(used) < 2:
        raise ValueError(f"{dataset_dir}: character {character!r} needs at least 2 clips for the collapse check")
    skeleton = SkeletonBatch.from_skeletons([bank.inputs[character]] * len(used))
    stats = representation_spread(model, torch.from_numpy(np.stack(roots)), torch.from_numpy(np.stack(rots)), skeleton)
    ratio = stats["h_across_clips"] / max(stats["h_across_frames"], 1e-12)
    return {**stats, "clips": len(used), "h_ratio": ratio, "collapsed": bool(ratio < COLLAPSE_RATIO)}
