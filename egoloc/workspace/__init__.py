"""Embedded workspace simulator: procedural apartments, a semantic ray-caster, robot motion.

``load(name)`` gives one of the five presets that stand in for the paper's HM3D scenes;
``generate(seed, nx, ny)`` makes new apartments the same way; ``load(folder)`` reads a
recording in the egoloc-frames format (``frames``, docs/frames.md). Anything offering the
``Workspace`` methods (render, step, is_free, sample_free_poses, boxes, camera) can replace it.
"""
import importlib

_HOME = {"Workspace": "world", "RASTER_M": "world", "SIM_VERSION": "world",
         "PRESETS": "presets", "load": "presets", "generate": "presets",
         "reference_boxes": "presets", "RecordedWorkspace": "frames",
         "Camera": "render", "MotionNoise": "motion", "SegmentationNoise": "noise"}
__all__ = list(_HOME)


def __getattr__(name):
    """Names load with their module on first use, so ``egoloc.workspace.motion`` stays light."""
    if name in _HOME:
        return getattr(importlib.import_module(f"egoloc.workspace.{_HOME[name]}"), name)
    raise AttributeError(f"module 'egoloc.workspace' has no attribute {name!r}")
