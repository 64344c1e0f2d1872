"""Evaluation splits (SAN / PALUM Table 1: sc/uc x sm/um) as data.

A *split spec* (TOML, see ``data_manifests/mixamo.toml``) names the training
characters, the test (unseen) characters and the unseen motions. Together with a
dataset's clip table it yields a *split manifest* (JSON): the training clips and,
for each of the four scenarios, the explicit evaluation pairs.

Definitions (SPEC.md, Evaluation):

- A character is *seen* when it is a training character; every test character
  is unseen. A motion (clip name) is *seen* unless the spec holds it out.
- The scenario of a pair is decided by its TARGET character and its clip:
  ``sc+sm``, ``sc+um``, ``uc+sm``, ``uc+um`` (``s``/``u`` = seen/unseen,
  ``c``/``m`` = character/motion).
- Source characters: any *other* character of the split (training or test) that
  has the clip. Retargeting evaluates a source motion against the target's own
  export of the same clip (Mixamo exports the same motion for every character),
  so the source may be unseen even when the target is seen and vice versa.
- ``kind`` is ``"intra"`` when source and target have the same topology
  signature (after the joint policy) and ``"cross"`` otherwise.
- A pair whose source and target clips differ in frame count is no pair: it is
  listed in ``excluded`` with the reason (``frame_mismatch = "pair"``, the
  default). With ``frame_mismatch = "clip"`` a clip whose frame count differs
  between any two characters of the split gives no evaluation pair at all.
- Training clips are training characters x seen motions, nothing else: unseen
  motions and test characters never appear there.

Readers get a :class:`SplitManifest` (:func:`read_manifest`, or
:meth:`SplitManifest.of` on a manifest dict): the validated JSON object (``raw``)
with its parts by name: ``characters_train``, ``characters_test``,
``training_clips``, ``validation_pairs``, :meth:`~SplitManifest.pairs` and
:meth:`~SplitManifest.excluded`. The file format is that JSON object's.

The core (:func:`parse_split_spec`, :func:`build_split_manifest`,
:func:`validate_manifest`) does no I/O; :func:`load_split_spec`,
:func:`write_manifest`, :func:`read_manifest`, :func:`read_split_inputs` and
:func:`split_dataset` are the file-level glue. The manifest is deterministic:
the same clip table, topology and spec give byte-identical JSON
(:func:`manifest_to_json`: sorted keys, sorted lists, no timestamps).

Modules: ``spec`` (the TOML spec, the held-out rule), ``build`` (spec + clip table ->
manifest), ``validate`` (the manifest's types and invariants), ``manifest`` (JSON text,
write, read, :class:`SplitManifest`), ``inputs`` (reading a dataset, :func:`split_dataset`)
and ``base`` (names and errors they share). Everything public is importable from here.
"""

from __future__ import annotations

from pipeline.splits.base import (
    KINDS, MANIFEST_FORMAT, SCENARIOS, SplitDatasetError, SplitError, SplitManifestError, SplitSpecError,
)
from pipeline.splits.build import build_split_manifest
from pipeline.splits.inputs import read_split_inputs, split_dataset
from pipeline.splits.manifest import ExcludedPair, SplitManifest, SplitPair, manifest_to_json, read_manifest, write_manifest
from pipeline.splits.spec import (  # noqa: F401  (the policy names: also pipeline.splits.*, not in __all__, as before)
    FRAME_MISMATCH_POLICIES, UNLISTED_POLICIES, UNSEEN_RULES, SplitSpec, UnseenMotions, choose_unseen_motions,
    clip_hash_unit, load_split_spec, parse_split_spec,
)
from pipeline.splits.validate import validate_manifest

__all__ = [
    "MANIFEST_FORMAT",
    "SCENARIOS",
    "KINDS",
    "SplitError",
    "SplitSpecError",
    "SplitDatasetError",
    "SplitManifestError",
    "UnseenMotions",
    "SplitSpec",
    "SplitPair",
    "ExcludedPair",
    "SplitManifest",
    "clip_hash_unit",
    "choose_unseen_motions",
    "parse_split_spec",
    "load_split_spec",
    "build_split_manifest",
    "validate_manifest",
    "manifest_to_json",
    "write_manifest",
    "read_manifest",
    "read_split_inputs",
    "split_dataset",
]
