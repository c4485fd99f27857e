"""The semantic vocabulary: label names, their ids and their display colours."""
import numpy as np

LABELS = ("wall", "floor", "ceiling", "bed", "door", "table", "sofa",
          "refrigerator", "tv", "other")
LABEL_ID = {name: i for i, name in enumerate(LABELS)}

# One colour per label (RGB, 0-255), in LABELS order.
LABEL_COLORS = np.array([
    (200, 200, 190),   # wall
    (140, 110, 80),    # floor
    (235, 235, 245),   # ceiling
    (60, 120, 220),    # bed
    (150, 60, 30),     # door
    (230, 170, 40),    # table
    (200, 50, 140),    # sofa
    (40, 200, 200),    # refrigerator
    (20, 20, 20),      # tv
    (110, 170, 90),    # other
], dtype=np.uint8)
assert len(LABEL_COLORS) == len(LABELS)
