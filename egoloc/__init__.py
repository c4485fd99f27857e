"""egoloc: active self-localization from coarse egocentric topological maps.

Importing the package loads only the label vocabulary; ``egoloc.workspace`` and
``egoloc.places`` load on first use.
"""
import importlib

from egoloc.labels import LABEL_ID, LABELS

__all__ = ["LABELS", "LABEL_ID", "workspace", "places"]


def __getattr__(name):
    if name in ("workspace", "places"):
        return importlib.import_module(f"egoloc.{name}")
    raise AttributeError(f"module 'egoloc' has no attribute {name!r}")
