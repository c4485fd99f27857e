"""``egoloc render`` and ``egoloc demo``: pictures of the presets and of single views."""
from __future__ import annotations

import os

import numpy as np

from egoloc import streams


def render(ws_name, pose, output="view.png", noise=0.0, rgb=False, seed=0):
    """Draw the view of ``pose`` (x m, y m, heading deg): clean labels, labels through
    segmentation noise of ``noise`` (1 = PSPNet-like), or the shaded picture when ``rgb``."""
    from egoloc import viz, workspace
    from egoloc.workspace import SegmentationNoise
    ws = workspace.load(ws_name)
    x, y, deg = pose
    if not ws.is_free(x, y):
        x0, y0, x1, y1 = ws.extent
        raise ValueError(f"pose ({x}, {y}) is not in free space of {ws.name} (the robot, radius "
                         f"0.1 m, must fit on the floor inside x {x0:g}..{x1:g}, y {y0:g}..{y1:g} "
                         f"m, clear of walls and furniture; see `egoloc workspace show`)")
    if noise < 0 or not np.isfinite(noise):
        raise ValueError(f"--noise must be a level >= 0 (0 = clean, 1 = PSPNet-like), got {noise}")
    theta = np.radians(deg)
    if rgb:
        image = ws.render_rgb(x, y, theta)
    else:
        clean, ids = ws.render_with_ids(x, y, theta)
        image = SegmentationNoise(noise)(clean, streams.generator(seed, "demo", 1), ids)
    title = f"{ws.name} pose ({x:g}, {y:g}, {deg:g} deg)" + (f", noise {noise:g}" if noise else "")
    viz.view_figure(image, output, title=title)
    return f"wrote {output}"


def show(ws_name, output="map.png"):
    """Draw the bird's-eye map of a preset with its 2 m grid."""
    from egoloc import viz, workspace
    viz.map_figure(workspace.load(ws_name), output)
    return f"wrote {output}"


def main(output="runs/demo", seed=0):
    """Maps of the five presets and a few clean / perceived views of each; one line each."""
    from egoloc import viz, workspace
    from egoloc.workspace import SegmentationNoise
    os.makedirs(output, exist_ok=True)
    lines, gallery = [], []
    for name in workspace.PRESETS:
        ws = workspace.load(name)
        poses = ws.sample_free_poses(3, streams.generator(seed, "demo", 0))
        viz.map_figure(ws, os.path.join(output, f"{name}_map.png"), poses)
        noise, rng = SegmentationNoise(), streams.generator(seed, "demo", 1)
        for i, p in enumerate(poses):
            clean, ids = ws.render_with_ids(*p)
            perceived = noise(clean, rng, ids)
            where = f"{name} pose ({p[0]:.2f}, {p[1]:.2f}, {np.degrees(p[2]):.0f} deg)"
            viz.views_figure([ws.render_rgb(*p), clean, perceived],
                             ["rgb (for people)", "clean labels", "perceived (default noise)"],
                             os.path.join(output, f"{name}_view{i}.png"), title=where)
            if i == 1:
                gallery.append((where, [(ws.render_rgb(*p), "rgb (for people)"),
                                        (clean, "clean labels"), (perceived, "perceived")]))
        lines.append(f"{name}: {len(ws.boxes)} boxes, map and {len(poses)} views in {output}/")
    viz.gallery_figure(gallery, os.path.join(output, "gallery.png"),
                       "Views of the presets: what the camera sees, its labels, and what the "
                       "robot perceives (ego-map nodes and edges drawn)")
    lines.append(f"one view of each preset: {output}/gallery.png")
    return "\n".join(lines)
