"""The one configuration of a PALUM model and its training objective.

Every checkpoint stores ``PalumConfig.to_dict()`` so it can say how it was made;
``PalumConfig.from_dict`` rebuilds the model from it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

ATTENTION_MODES = ("joint", "factorised")
LR_SCHEDULES = ("constant", "cosine")


#: Training objectives: PalumConfig fields applied on top of a preset (``palum-batch train
#: --objective``). ``paired``, the default, is the shipped model's base recipe
#: (models/palum-small/train-config.toml, docs/TRAINING.md): paired supervision only (positions,
#: 6D rotations, frame-to-frame displacements against the target's own take of the clip; a
#: character with no partner for a clip is its own, plain reconstruction), the root predicted as a
#: residual of the source's path, the decoder attending to the source's joint tokens, batch 16,
#: lr 1e-3 on a cosine schedule with 200 warm-up steps. ``paper`` is the paper's unpaired
#: L_rec + 20 L_cyc + 7 L_root and nothing else (on CPU it collapses: README, Results).
OBJECTIVES: dict[str, dict[str, Any]] = {
    "paired": dict(batch_size=16, lambda_rec=0.0, lambda_cyc=0.0, lambda_root=0.0, lambda_paired=1.0,
                   lambda_paired_rot=1.0, lambda_paired_vel=10.0, paired_self_prob=0.1, lr=1e-3,
                   lr_schedule="cosine", warmup_steps=200, decoder_joint_memory=True, root_residual=True),
    "paper": dict(),
}


@dataclass(frozen=True)
class PalumConfig:
    # --- architecture -----------------------------------------------------------
    # The paper prints none of the widths below; the defaults (= the "paper" preset)
    # are a GPU-sized guess, the CPU presets shrink them.
    # Width of every token (joint, group slot, part query).
    d_model: int = 256
    # m: learnable queries per body-part group, so M = 6 * m part tokens per frame.
    queries_per_group: int = 4
    n_heads: int = 8
    # Temporal transformer blocks in E and decoder blocks in D.
    encoder_layers: int = 4
    decoder_layers: int = 4
    # Hidden width of the feed-forward sublayers (4 * d_model, as in most transformers).
    ff_dim: int = 1024
    dropout: float = 0.1
    # Size of one joint-name embedding; must equal the name encoder's output size
    # (T5-small 512, T5-base 768, the offline built-in encoder 64). Checkpoints
    # record it next to the encoder id.
    name_emb_dim: int = 512
    # Frames per training window (paper: 64 frames at 30 fps).
    window: int = 64
    # How E's temporal transformer attends:
    #   "joint":      every block attends over all T*M tokens at once (the paper);
    #   "factorised": time attention per part token, then part attention per frame.
    #                 O(T^2 + M^2) instead of O((T*M)^2): the practical choice on CPU.
    attention: str = "joint"

    # Scale of the decoder's uniform input noise (1 = the paper's U[0, 1); 0 = a learned
    # constant query per joint, so the output is deterministic without a seed).
    decoder_noise_scale: float = 1.0
    # Beyond the paper (both off = Figure 2): let D cross-attend to the source's joint tokens
    # (before pooling) beside MLP(H), a direct path for per-joint detail; and predict the
    # root as a displacement from the source's root path (both in root-height units).
    decoder_joint_memory: bool = False
    root_residual: bool = False
    # How the source's horizontal root path is scaled onto the target (inference always; the
    # decoder's base path with root_residual): by (H_B / H_A)^w * (R_B / R_A)^(1 - w), H the
    # SAN height and R the rest root height of each skeleton. w = 0 is the rest root height
    # ratio of the paper and the copy baseline; w = 0.3 is the least-squares fit of the stride
    # ratios among the training characters' paired training clips (docs/TRAINING.md).
    root_scale_height_weight: float = 0.0

    # --- ablation switches (paper, Ablation Study) -------------------------------
    # False = disjoint groups: a joint shared by several groups (root, spine top)
    # stays only in the first group that holds it, which is the torso.
    shared_joints: bool = True
    # False zeroes the root-relative joint positions in E's input (the root's own
    # trajectory stays, or the root motion could not be reconstructed at all).
    use_position_features: bool = True
    # Probability of zeroing a (non-root) joint's motion token before pooling, per
    # sample and joint, in training mode only (MoMa-style masking; the paper found it hurts).
    joint_mask_prob: float = 0.0

    # --- objective ----------------------------------------------------------------
    # The paper's unpaired objective: L = lambda_rec L_rec + lambda_cyc L_cyc + lambda_root L_root.
    lambda_rec: float = 1.0
    lambda_cyc: float = 20.0
    lambda_root: float = 7.0
    # Stop the gradient of H_A inside L_cyc, so the cycle term cannot pull H_A towards a
    # motion-independent constant (the collapse of docs/TRAINING.md).
    cyc_stop_gradient: bool = False
    # lambda_cyc is raised linearly from 0 over this many steps (0: constant).
    cyc_warmup_steps: int = 0
    # Paired supervision (palum/train/paired.py): D(E(M_A), S_B) against the real M_B of the same
    # clip on another training character. 0 everywhere = the paper's unpaired objective.
    #   lambda_paired:     global joint positions, units of B's rest root height, squared
    #   lambda_paired_rot: 6D local rotations
    #   lambda_paired_vel: frame-to-frame joint displacements (smoothness, foot sliding)
    #   lambda_paired_contact: horizontal foot displacement on B's planted-foot frames
    lambda_paired: float = 0.0
    lambda_paired_rot: float = 0.0
    lambda_paired_vel: float = 0.0
    lambda_paired_contact: float = 0.0
    # Probability that a paired sample's target is its own source character.
    paired_self_prob: float = 0.0
    # Proportion augmentation of paired samples (palum/train/paired.py ProportionAugment): with
    # probability augment_prob per side, the torso, legs, arms and head of the source and/or
    # target are scaled by factors in [1 / (1 + s), 1 + s], s = augment_proportions (0 = off).
    augment_proportions: float = 0.0
    augment_prob: float = 0.5
    # Rig augmentation of paired samples (palum/train/rig_augment.py): with probability augment_rig_prob
    # per side, the arms' rest pose turns by up to augment_rest_degrees (the legs' by a third),
    # the window's rotations conjugated so the ground truth is exact (0 = off); independently,
    # with probability augment_rename_prob, the side takes UE5 or Rigify joint names.
    augment_rest_degrees: float = 0.0
    augment_rename_prob: float = 0.0
    augment_rig_prob: float = 0.5

    # --- optimisation (AdamW) ----------------------------------------------------
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.99)
    # The paper prints a weight decay of 0.999, which reads like a typo (a decay
    # coefficient close to 1 next to betas (0.9, 0.99)); AdamW's usual 0.01 is the
    # default here. Record the value used with every run.
    weight_decay: float = 0.01
    batch_size: int = 16
    # Linear warm-up over warmup_steps, then "constant" (the paper) or "cosine" decay to
    # lr * min_lr_ratio at the run's last step.
    lr_schedule: str = "constant"
    warmup_steps: int = 200
    min_lr_ratio: float = 0.05

    def __post_init__(self) -> None:
        if self.attention not in ATTENTION_MODES:
            raise ValueError(f"attention must be one of {ATTENTION_MODES}, got {self.attention!r}")
        if self.d_model % self.n_heads != 0:
            raise ValueError(f"d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})")
        if self.d_model % 2 != 0:
            raise ValueError(f"d_model must be even for sinusoidal encodings, got {self.d_model}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not 0.0 <= self.paired_self_prob <= 1.0:
            raise ValueError(f"paired_self_prob must be in [0, 1], got {self.paired_self_prob}")
        if not (0.0 <= self.augment_rig_prob <= 1.0 and 0.0 <= self.augment_rename_prob <= 1.0
                and 0.0 <= self.augment_rest_degrees <= 90.0):
            raise ValueError(f"augment_rig_prob and augment_rename_prob must be in [0, 1] and "
                             f"augment_rest_degrees in [0, 90], got {self.augment_rig_prob}, "
                             f"{self.augment_rename_prob} and {self.augment_rest_degrees}")
        if not 0.0 <= self.augment_prob <= 1.0 or self.augment_proportions < 0:
            raise ValueError(f"augment_prob must be in [0, 1] and augment_proportions >= 0, got "
                             f"{self.augment_prob} and {self.augment_proportions}")
        if not 0.0 <= self.joint_mask_prob < 1.0:
            raise ValueError(f"joint_mask_prob must be in [0, 1), got {self.joint_mask_prob}")
        object.__setattr__(self, "betas", tuple(self.betas))

    @property
    def paired(self) -> bool:
        """True when the objective has a paired term (training then reads paired windows)."""
        return (self.lambda_paired + self.lambda_paired_rot + self.lambda_paired_vel
                + self.lambda_paired_contact) > 0

    @property
    def unpaired_terms(self) -> bool:
        """True when any of the paper's terms (L_rec, L_cyc, L_root) has a weight."""
        return (self.lambda_rec + self.lambda_cyc + self.lambda_root) > 0

    @property
    def part_tokens(self) -> int:
        """M = 6 * m: part tokens per frame in the motion representation H."""
        return 6 * self.queries_per_group

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "PalumConfig":
        """A named configuration, optionally with some fields overridden.

        - ``"tiny"``: unit tests (about 45k parameters, 16-D name embeddings).
        - ``"small"``: about 3,500 steps in an hour on 2 CPU cores (about 1 s per step of
          8 windows of 64 frames, ~30 joints). Factorised attention, since joint attention
          over 64 * 24 tokens is too slow there; no dropout, since such short runs do not
          overfit and dropout costs CPU time.
        - ``"paper"``: the paper's setting (batch 16, joint attention), for GPUs.
        """
        presets = {
            "tiny": dict(d_model=32, queries_per_group=2, n_heads=2, encoder_layers=1, decoder_layers=1,
                         ff_dim=64, dropout=0.0, name_emb_dim=16, attention="factorised"),
            "small": dict(d_model=64, queries_per_group=4, n_heads=4, encoder_layers=2, decoder_layers=2,
                          ff_dim=128, dropout=0.0, attention="factorised", batch_size=8),
            "paper": dict(),
        }
        if name not in presets:
            raise ValueError(f"unknown preset {name!r}; choose one of {sorted(presets)}")
        cls._check_fields(overrides)
        return replace(cls(), **{**presets[name], **overrides})

    @classmethod
    def recipe(cls, preset: str, objective: str = "paired", **overrides: Any) -> "PalumConfig":
        """:meth:`preset` with the :data:`OBJECTIVES` entry ``objective`` on top, then ``overrides``
        (what ``palum-batch train`` builds: --preset, --objective, then --config and --set)."""
        if objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {objective!r}; choose one of {sorted(OBJECTIVES)}")
        return cls.preset(preset, **{**OBJECTIVES[objective], **overrides})

    @classmethod
    def _check_fields(cls, values: dict[str, Any]) -> None:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown PalumConfig fields {unknown}; known fields are {sorted(known)}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (betas as a list)."""
        values = asdict(self)
        values["betas"] = list(self.betas)
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "PalumConfig":
        cls._check_fields(values)
        return cls(**values)


def read_config_file(path) -> dict[str, Any]:
    """The PalumConfig fields of a TOML (``.toml``) or JSON file (what ``palum-batch train --config``
    applies). Raises ValueError naming the file when it cannot be read or parsed, or holds no table."""
    import json
    import tomllib
    from pathlib import Path

    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
        values = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except OSError as error:
        raise ValueError(f"{path}: cannot read the config file: {error.strerror or error}") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not a valid config file: {error}") from None
    if not isinstance(values, dict):
        raise ValueError(f"{path}: not a valid config file: expected a table of fields, got {type(values).__name__}")
    return values
