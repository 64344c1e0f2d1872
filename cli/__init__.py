"""Thin Click commands over the `pipeline` and `palum` libraries."""

from pipeline import __version__

__all__ = ["__version__"]
