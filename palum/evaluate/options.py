"""Option values and help texts that ``palum-batch --help`` shows, kept apart from the modules
that use them (palum.evaluate.render, palum.evaluate.run import numpy, pandas, pyarrow, Pillow), so listing a
command's options imports nothing heavy."""

from __future__ import annotations

from dataclasses import dataclass

#: Render views: name -> (yaw, elevation) in degrees (palum.evaluate.render).
VIEWS = {"three-quarter": (35.0, 15.0), "side": (90.0, 0.0), "front": (0.0, 0.0)}

ADDRESS_NOTES = ("The directory decides which: a dataset has manifest.json + skeletons.parquet, a results "
                 "directory has parts/. Clip names may contain spaces (quote the address) and '::'.")
ADDRESS_HELP = ("DATASET::CHARACTER::CLIP (a clip of an ingested dataset) or "
                "RESULTS::TARGET::SOURCE_CHARACTER::CLIP (a `retarget` results row: source, result and ground "
                "truth). " + ADDRESS_NOTES)


@dataclass(frozen=True)
class EvalOptions:
    """Thresholds of the secondary metrics (fractions of the target's height, heights per second)."""

    # The contact rule's fields and defaults (pipeline.quality.contact.ContactRule, the one home of
    # the rule): foot within 2 % of the height above its lowest point in the clip, moving slower
    # than 0.15 heights/s in the ground truth; Y up.
    contact_height: float = 0.02
    contact_speed: float = 0.15
    up_axis: int = 1
