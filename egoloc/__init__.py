"""egoloc: active self-localization from coarse egocentric topological maps."""

LABELS = ("wall", "floor", "ceiling", "bed", "door", "table", "sofa",
          "refrigerator", "tv", "other")
LABEL_ID = {name: i for i, name in enumerate(LABELS)}

from egoloc import workspace, places  # noqa: E402  (LABELS must exist first)

__all__ = ["LABELS", "LABEL_ID", "workspace", "places"]
