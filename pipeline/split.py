"""Old name of :mod:`pipeline.bone_split` (the SAN bone split), re-exported for one importer.

Only ``pipeline/ingest.py`` still imports this module; it is being edited on another branch
and is left alone here. Once it imports ``.bone_split`` this file goes.
"""

from .bone_split import SAN_END_JOINTS, SAN_SPLIT_JOINTS, can_san_split, san_split, split_bone

__all__ = ["SAN_END_JOINTS", "SAN_SPLIT_JOINTS", "can_san_split", "san_split", "split_bone"]
