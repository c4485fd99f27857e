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

# Label spaces a recording (egoloc.workspace.frames) may use, each a table source id -> egoloc
# label; an id a table does not list is "other".
# ADE20K-150 scene parsing, 0-based ids as PSPNet-style models output them (objectInfo150 of
# the MIT scene-parsing benchmark, Zhou et al. 2017, minus one). Borderline choices: armchair
# (30) is "sofa", as the simulator labels armchairs; desk (33), coffee table (64) and kitchen
# island (73) are "table"; cabinet (10), counter (45), countertop (70), swivel chair (75) and
# screen / projection screen (130) are "other"; screen door (58) is "door".
ADE20K150 = {0: "wall", 3: "floor", 5: "ceiling", 7: "bed", 14: "door", 58: "door",
             15: "table", 33: "table", 64: "table", 73: "table", 23: "sofa", 30: "sofa",
             50: "refrigerator", 89: "tv", 141: "tv", 143: "tv"}
ADE20K150_SIZE = 150
# Matterport3D / HM3D mpcat40 (mpcat40.tsv of the Matterport3D toolkit: 0 void, 1 wall,
# 2 floor, 3 chair, 4 door, 5 table, ..., 10 sofa, 11 bed, 17 ceiling, 22 tv_monitor, ...,
# 40 misc, 41 unlabeled). mpcat40 has no refrigerator: it is inside 37 "appliances" with
# washers and stoves, so a mpcat40 recording never shows "refrigerator" (map the raw category
# names yourself, with a custom table, to keep it).
MPCAT40 = {1: "wall", 2: "floor", 17: "ceiling", 11: "bed", 4: "door", 5: "table",
           10: "sofa", 22: "tv"}
MPCAT40_SIZE = 42
# What `egoloc export --labels ade20k150` writes for each egoloc label (reads back the same).
ADE20K150_OF = {"wall": 0, "floor": 3, "ceiling": 5, "bed": 7, "door": 14, "table": 15,
                "sofa": 23, "refrigerator": 50, "tv": 89, "other": 24}   # 24: shelf
