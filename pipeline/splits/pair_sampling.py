"""Which evaluation pairs a small run takes (``evaluate --limit-pairs N``, ``variants --limit-pairs N``).

A split manifest lists its pairs sorted by target, clip and source, so the first pairs of a cell
are one target character and a few clips: a smoke run that took them measured one target and
could show the opposite of the full run (issue 21, item 10). :func:`stratified_indices` spreads
the ``N`` pairs instead, deterministically:

1. **Over the cells** (scenario x kind): the cells take turns, in scenario then kind order, each
   taking one pair per turn until ``N`` are taken or it has none left; so with ``N`` >= the
   number of cells every cell that has pairs gets some, and the counts differ by at most one
   (unless a cell runs out).
2. **Within a cell, over the character pairs** (source, target): each pick takes a character
   pair used least often so far in the cell; among those, one whose less used character (source
   or target) is used least, then one whose more used character is used least; a tie goes to a
   seeded random order. So the cell's picks cover every character pair before repeating one,
   and every pick covers a source or target character not yet taken while there is one (a cell
   with S sources and T targets has them all within its first S + T picks).
3. **Within a character pair, over the clips**: the clip used least often so far in the cell,
   a tie going to a seeded shuffle of the pair's clips.

The randomness is ``random.Random("<seed>/<scenario>/<kind>")`` (string seeds are hashed with
SHA-512, so the choice does not depend on the Python process or ``PYTHONHASHSEED``), seed
:data:`SAMPLE_SEED` unless given. The same manifest, ``N`` and seed give the same pairs; a limit
at or above the number of pairs takes them all, unchanged. The chosen pairs come back in the
manifest's order.
"""

from __future__ import annotations

import random
from collections import Counter
from typing import Hashable, Sequence

__all__ = ["SAMPLE_SEED", "stratified_indices", "cell_quotas", "sampling_note"]

#: The seed of the tie-breaking order (see the module docstring).
SAMPLE_SEED = 0


def _cell_rank(cell: tuple) -> tuple:
    from pipeline.splits import KINDS, SCENARIOS

    scenario, kind = (tuple(cell) + ("", ""))[:2]
    return (SCENARIOS.index(scenario) if scenario in SCENARIOS else len(SCENARIOS), str(scenario),
            KINDS.index(kind) if kind in KINDS else len(KINDS), str(kind))


def cell_quotas(sizes: dict[Hashable, int], limit: int) -> dict[Hashable, int]:
    """How many pairs each cell gets of ``limit``: the cells (scenario then kind order) take one
    pair per turn until ``limit`` are taken or every cell is exhausted."""
    order = sorted((c for c, n in sizes.items() if n > 0), key=_cell_rank)
    quota = dict.fromkeys(sizes, 0)
    left = max(int(limit), 0)
    while left and order:
        for cell in list(order):
            if not left:
                break
            quota[cell] += 1
            left -= 1
            if quota[cell] == sizes[cell]:
                order.remove(cell)
    return quota


def _cell_picks(members: list[int], sources: Sequence, clips: Sequence, targets: Sequence, count: int,
                rng: random.Random) -> list[int]:
    by_pair: dict[tuple, list[int]] = {}
    for i in members:
        by_pair.setdefault((sources[i], targets[i]), []).append(i)
    for indices in by_pair.values():
        rng.shuffle(indices)
    tie = {p: rng.random() for p in by_pair}
    pair_used, source_used, target_used, clip_used = Counter(), Counter(), Counter(), Counter()
    picks = []
    for _ in range(count):
        pair = min((p for p, left in by_pair.items() if left),
                   key=lambda p: (pair_used[p], min(source_used[p[0]], target_used[p[1]]),
                                  max(source_used[p[0]], target_used[p[1]]), tie[p]))
        left = by_pair[pair]
        at = min(range(len(left)), key=lambda j: (clip_used[clips[left[j]]], j))
        index = left.pop(at)
        picks.append(index)
        pair_used[pair] += 1
        source_used[pair[0]] += 1
        target_used[pair[1]] += 1
        clip_used[clips[index]] += 1
    return picks


def stratified_indices(cells: Sequence[tuple], sources: Sequence, clips: Sequence, targets: Sequence,
                       limit: int | None, seed: int = SAMPLE_SEED) -> list[int]:
    """Indices (ascending) of the at most ``limit`` pairs a small run takes: pair ``i`` is
    (``cells[i]`` = (scenario, kind), ``sources[i]``, ``clips[i]``, ``targets[i]``). ``None``
    or a limit at or above the number of pairs takes every pair. See the module docstring."""
    total = len(cells)
    if limit is None or limit >= total:
        return list(range(total))
    members: dict[tuple, list[int]] = {}
    for i, cell in enumerate(cells):
        members.setdefault(tuple(cell), []).append(i)
    quotas = cell_quotas({c: len(m) for c, m in members.items()}, limit)
    chosen: list[int] = []
    for cell, indices in members.items():
        if quotas[cell]:
            rng = random.Random("/".join(map(str, (seed, *cell))))
            chosen += _cell_picks(indices, sources, clips, targets, quotas[cell], rng)
    return sorted(chosen)


def sampling_note(limit: int | None, seed: int = SAMPLE_SEED) -> str | None:
    """How a limited run chose its pairs, for its report (None without a limit)."""
    if limit is None:
        return None
    return (f"stratified: {limit} pairs spread over the scenario x kind cells, then over each cell's character "
            f"pairs, characters and clips (pipeline/splits/pair_sampling.py, seed {seed})")
