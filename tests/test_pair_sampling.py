"""The pairs a small run takes (pipeline/splits/pair_sampling.py; issue 21, item 10): stratified over the
cells, then over each cell's character pairs, characters and clips; seeded and deterministic."""

from __future__ import annotations

import itertools
from collections import Counter

import pandas as pd
import pytest

from palum.evaluate.run import limit_pairs
from pipeline.splits.pair_sampling import cell_quotas, stratified_indices
from pipeline.splits import KINDS, SCENARIOS

SOURCES = {"intra": ["A", "B", "C", "D", "E"], "cross": ["P", "Q", "R"]}
TARGETS = {"sc+sm": ["T1", "T2", "T3", "T4"], "sc+um": ["T1", "T2", "T3", "T4"], "uc+sm": ["U1", "U2"],
           "uc+um": ["U1", "U2"]}
CLIPS = {"sc+sm": [f"m{i}" for i in range(7)], "sc+um": ["u0", "u1", "u2"], "uc+sm": [f"m{i}" for i in range(7)],
         "uc+um": ["u0", "u1", "u2"]}


def manifest_like_pairs(drop_every: int = 0) -> pd.DataFrame:
    """Pairs of the 8 cells in a split manifest's order (scenario, then target, clip, source): every
    (source, target, clip) of the cell, less every ``drop_every``-th when given (uneven cells)."""
    rows = []
    for scenario in SCENARIOS:
        cell_rows = [(scenario, kind, s, c, t) for t in TARGETS[scenario] for c in CLIPS[scenario]
                     for kind in KINDS for s in SOURCES[kind]]
        rows += [r for i, r in enumerate(cell_rows) if not drop_every or i % drop_every]
    return pd.DataFrame(rows, columns=["scenario", "kind", "source_character", "clip", "target_character"])


def _per_cell(picked: pd.DataFrame):
    return picked.groupby(["scenario", "kind"])


def test_exactly_n_or_all_in_manifest_order():
    pairs = manifest_like_pairs()
    for n in (1, 7, 8, 9, 64, 100, len(pairs) - 1):
        picked = limit_pairs(pairs, n)
        assert len(picked) == n and not picked.duplicated().any()
        positions = pairs.reset_index().merge(picked, on=list(pairs.columns))["index"]
        assert positions.is_monotonic_increasing                  # manifest order kept
    for n in (None, len(pairs), len(pairs) + 5):
        assert limit_pairs(pairs, n).equals(pairs)                  # a full run: every pair, unchanged
    assert stratified_indices([], [], [], [], 3) == []


def test_deterministic_and_seeded():
    pairs = manifest_like_pairs()
    first = limit_pairs(pairs, 40)
    assert limit_pairs(pairs, 40).equals(first)
    assert limit_pairs(pairs.copy(), 40, seed=0).equals(first)
    other = limit_pairs(pairs, 40, seed=1)
    assert len(other) == 40 and not other.equals(first)
    assert other.groupby(["scenario", "kind"]).size().equals(first.groupby(["scenario", "kind"]).size())  # quotas


def test_every_cell_gets_its_share():
    pairs = manifest_like_pairs()
    for n in (8, 12, 64):
        sizes = _per_cell(limit_pairs(pairs, n)).size()
        assert len(sizes) == 8 and sizes.max() - sizes.min() <= 1 and sizes.sum() == n
    # the cells take turns in scenario then kind order; an exhausted cell drops out
    assert cell_quotas({("sc+sm", "cross"): 5, ("sc+sm", "intra"): 1, ("uc+um", "intra"): 0}, 4) == {
        ("sc+sm", "cross"): 3, ("sc+sm", "intra"): 1, ("uc+um", "intra"): 0}
    small = pairs[(pairs["scenario"] != "sc+sm") | (pairs.index % 50 == 0)].reset_index(drop=True)
    picked = limit_pairs(small, 200)
    assert len(picked) == 200 and _per_cell(picked).ngroups == 8


@pytest.mark.parametrize("drop_every", [0, 3])
def test_each_cell_covers_its_characters_and_spreads_its_clips(drop_every):
    pairs = manifest_like_pairs(drop_every)
    cells = dict(list(_per_cell(pairs)))
    # a cell with S sources and T targets has them all within S + T picks
    need = max(len(set(c["source_character"])) + len(set(c["target_character"])) for c in cells.values())
    picked = limit_pairs(pairs, need * len(cells))
    for key, got in _per_cell(picked):
        full = cells[key]
        assert set(got["source_character"]) == set(full["source_character"]), key
        assert set(got["target_character"]) == set(full["target_character"]), key
        char_pairs = Counter(zip(got["source_character"], got["target_character"]))
        assert max(char_pairs.values()) == 1 or len(char_pairs) == full.groupby(
            ["source_character", "target_character"]).ngroups          # every character pair before a repeat
        clips = Counter(got["clip"])
        if not drop_every:   # every (character pair, clip) exists: clips are taken evenly
            assert max(clips.values()) - min(clips.values()) <= 1 and len(clips) == min(len(got), full["clip"].nunique())


def test_first_n_of_the_manifest_would_have_been_one_target():
    """What the issue saw: the manifest's first pairs of a cell are one target; the stratified
    pick spreads over them all with as few as 2 pairs per cell per target."""
    pairs = manifest_like_pairs()
    head = _per_cell(pairs).head(4)
    assert _per_cell(head)["target_character"].nunique().max() == 1
    picked = limit_pairs(pairs, 4 * 8)
    assert (_per_cell(picked)["target_character"].nunique()
            == _per_cell(pairs)["target_character"].nunique()).all()


def test_unknown_cells_and_kinds_are_still_taken():
    cells = [("sc+sm", "intra"), ("other", "x"), ("sc+sm", "intra"), ("other", "x")]
    chosen = stratified_indices(cells, ["a", "b", "c", "d"], ["k"] * 4, ["t"] * 4, 2)
    assert len(chosen) == 2 and {cells[i] for i in chosen} == {("sc+sm", "intra"), ("other", "x")}
    assert list(itertools.islice(chosen, 3)) == sorted(chosen)
