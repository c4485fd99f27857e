"""Pictures: bird's-eye maps and label views (matplotlib, Agg backend)."""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from egoloc.fileio import atomic  # noqa: E402
from egoloc.labels import LABEL_COLORS, LABEL_ID, LABELS  # noqa: E402
from egoloc.workspace.render import colorize  # noqa: E402

_FLOOR_LIKE = (LABEL_ID["floor"], LABEL_ID["ceiling"])


def draw_map(ax, ws, grid_m=2.0, rooms=True):
    """Bird's-eye view of a workspace on ``ax``: boxes coloured by label (lower boxes
    first, so tall ones stay visible), the ``grid_m`` place grid, room names."""
    x0, y0, x1, y1 = ws.extent
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=LABEL_COLORS[1] / 255 * 0.5 + 0.5))
    if not len(ws.boxes):           # a recording: its free space, occupied cells dark
        ax.imshow(~ws.free_map, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys",
                  vmin=0, vmax=2.5, interpolation="nearest")
    order = np.argsort(ws.boxes[:, 5])
    for b in ws.boxes[order]:
        lab = int(b[6])
        if lab in _FLOOR_LIKE:
            continue
        overhead = b[2] >= 2.0          # ceiling lamps: outlines, not to hide the furniture
        ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], lw=0.6 if overhead else 0,
                               fill=not overhead, color=LABEL_COLORS[lab] / 255,
                               ls=":" if overhead else "-"))
    if grid_m:
        for gx in np.arange(x0, x1 + 1e-9, grid_m):
            ax.axvline(gx, color="k", lw=0.3, alpha=0.35)
        for gy in np.arange(y0, y1 + 1e-9, grid_m):
            ax.axhline(gy, color="k", lw=0.3, alpha=0.35)
    if rooms:
        for room in ws.rooms:
            r = room.rect
            ax.text((r[0] + r[2]) / 2, (r[1] + r[3]) / 2, room.kind, ha="center", va="center",
                    fontsize=6, alpha=0.6)
    ax.set_xlim(x0 - 0.2, x1 + 0.2)
    ax.set_ylim(y0 - 0.2, y1 + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def label_legend(fig, labels=None, **kw):
    """A legend with one patch per label (all labels by default)."""
    labels = range(len(LABELS)) if labels is None else labels
    handles = [Patch(color=LABEL_COLORS[i] / 255, label=LABELS[i]) for i in labels]
    return fig.legend(handles=handles, **kw)


def save(fig, path, dpi=120):
    """Write a figure atomically (``fileio.atomic``; PNG unless the name says otherwise) and
    close it."""
    try:
        with atomic(path) as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight",
                        format=os.path.splitext(path)[1][1:] or "png")
    finally:
        plt.close(fig)


def map_figure(ws, path, poses=None):
    """Save a bird's-eye map of ``ws`` (with optional (n, 3) poses drawn as arrows)."""
    x0, y0, x1, y1 = ws.extent
    fig, ax = plt.subplots(figsize=(2 + 0.5 * (x1 - x0), 1 + 0.5 * (y1 - y0)))
    draw_map(ax, ws)
    if poses is not None:
        poses = np.atleast_2d(poses)
        ax.quiver(poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2]),
                  color="red", scale=25, width=0.004)
    ax.set_title(f"{ws.name}: {x1 - x0:.0f} m x {y1 - y0:.0f} m, 2 m grid")
    label_legend(fig, [i for i in range(len(LABELS)) if i not in _FLOOR_LIKE],
                 loc="upper center", ncol=8, fontsize=7, bbox_to_anchor=(0.5, 0.0))
    save(fig, path)


def view_figure(image, path, title="", legend=True):
    """Save one view: a label image (H, W) is colour-coded, an RGB image shown as is."""
    fig, ax = plt.subplots(figsize=(4.2, 4.6))
    rgb = colorize(image) if image.ndim == 2 else image
    ax.imshow(rgb, interpolation="nearest")
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)
    if legend and image.ndim == 2:
        label_legend(fig, np.unique(image), loc="lower center", ncol=5, fontsize=7)
    save(fig, path)


def views_figure(images, titles, path, title=""):
    """Save several views side by side (label images colour-coded) with one legend."""
    fig, axes = plt.subplots(1, len(images), figsize=(3.2 * len(images), 3.8))
    present = set()
    for ax, img, t in zip(np.atleast_1d(axes), images, titles):
        ax.imshow(colorize(img) if img.ndim == 2 else img, interpolation="nearest")
        ax.set_title(t, fontsize=8)
        ax.set_axis_off()
        if img.ndim == 2:
            present |= set(np.unique(img).tolist())
    fig.suptitle(title, fontsize=9)
    label_legend(fig, sorted(present), loc="lower center", ncol=10, fontsize=7)
    save(fig, path)


def gallery_figure(rows, path, title=""):
    """A grid of views, one row per pose: ``rows`` of (row title, [(image, column title)]);
    label images are colour-coded, and a perceived one gets its ego-map drawn on it."""
    from egoloc.scene_graph import parse
    n_cols = max(len(r[1]) for r in rows)
    fig, axes = plt.subplots(len(rows), n_cols, figsize=(2.6 * n_cols, 2.6 * len(rows) + 0.6),
                             squeeze=False)
    present = set()
    for (row_title, cells), row_axes in zip(rows, axes):
        for j, (ax, (img, col_title)) in enumerate(zip(row_axes, cells)):
            ax.imshow(colorize(img) if img.ndim == 2 else img, interpolation="nearest")
            if img.ndim == 2:
                present |= set(np.unique(img).tolist())
                if col_title.startswith("perceived"):
                    emap = parse(img)
                    draw_graph(ax, emap)
                    col_title += f": {emap.n_nodes} nodes"
            ax.set_title(f"{row_title}\n{col_title}" if j == 0 else col_title, fontsize=7)
            ax.set_axis_off()
    fig.suptitle(title, fontsize=9)
    label_legend(fig, sorted(present), loc="lower center", ncol=10, fontsize=7)
    save(fig, path)


def draw_graph(ax, emap):
    """Overlay an EgoMap on its view: nodes at bounding-box centres, edges as lines."""
    if emap.n_nodes == 0:
        return
    b = emap.boxes.astype(float)
    cu, cv = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
    for s, t in emap.edge_index.T:
        if s < t:
            ax.plot([cu[s], cu[t]], [cv[s], cv[t]], color="k", lw=0.8, alpha=0.7)
    ax.scatter(cu, cv, s=40, c=LABEL_COLORS[emap.node_labels] / 255, edgecolors="k", zorder=3)


def _draw_viewpoint(ax_view, ax_map, ws, places, pose, view, emap, particles, top1, traj):
    """One viewpoint: its perceived view with the parsed graph (``ax_view``), and the map with
    the trajectory ``traj`` (n, 2) so far, the particles and the top-1 place class."""
    ax_view.imshow(colorize(view), interpolation="nearest")
    draw_graph(ax_view, emap)
    ax_view.set_axis_off()
    draw_map(ax_map, ws, rooms=False)
    p = particles[:: max(1, len(particles) // 3000)]
    ax_map.scatter(p[:, 0], p[:, 1], s=0.5, c="tab:purple", alpha=0.4)
    ax_map.plot(traj[:, 0], traj[:, 1], "-o", color="red", ms=3, lw=1.2)
    ax_map.quiver(pose[0], pose[1], np.cos(pose[2]), np.sin(pose[2]), color="red", scale=12,
                  width=0.01)
    if top1 >= 0:
        g = places.class_centres()[top1]
        cm = places.cell_m
        ax_map.add_patch(Rectangle((g[0] - cm / 2, g[1] - cm / 2), cm, cm, fill=False,
                                   ec="blue", lw=1.5))
        ax_map.quiver(g[0], g[1], np.cos(g[2]), np.sin(g[2]), color="blue", scale=12,
                      width=0.01)
    ax_map.set_xlabel("")
    ax_map.set_ylabel("")
    ax_map.tick_params(labelsize=6)


def viewpoint_image(ws, places, pose, view, emap, particles, top1):
    """(H, W, 3) uint8 picture of one viewpoint (``_draw_viewpoint``), for an env's render."""
    fig, (ax_view, ax_map) = plt.subplots(1, 2, figsize=(7, 3.4))
    _draw_viewpoint(ax_view, ax_map, ws, places, pose, view, emap, particles, top1,
                    np.asarray(pose)[None, :2])
    ax_view.set_title(f"top-1 {top1}", fontsize=8)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def episode_figure(ws, places, result, actions, path, title=""):
    """The paper's Fig. 6: each viewpoint's perceived view with its parsed graph (top) and
    the map with the trajectory so far and the particle cloud after that cycle (bottom)."""
    cycles = result.cycles
    n = len(cycles)
    x0, y0, x1, y1 = ws.extent
    aspect = (y1 - y0) / (x1 - x0)
    fig, axes = plt.subplots(2, n, figsize=(3.4 * n, 3.4 + 3.4 * aspect), squeeze=False)
    traj = np.array([c.pose for c in cycles])
    for t, c in enumerate(cycles):
        _draw_viewpoint(axes[0, t], axes[1, t], ws, places, c.pose, c.view, c.emap,
                        c.particles, c.top1, traj[:t + 1])
        ok = "correct" if c.top1 == c.true_class else "wrong"
        act = (f"next: rotate {actions[c.action][0]:g} deg, forward {actions[c.action][1]:g} m"
               if c.action >= 0 else "last viewpoint")
        axes[0, t].set_title(f"t={t + 1}: top-1 {c.top1} ({ok}), true {c.true_class}\n{act}",
                             fontsize=7)
    fig.suptitle(title + "   (red: robot, purple: particles, blue: top-1 place class)",
                 fontsize=9)
    label_legend(fig, [i for i in range(len(LABELS)) if i != LABEL_ID["floor"]],
                 loc="lower center", ncol=9, fontsize=7)
    save(fig, path)
