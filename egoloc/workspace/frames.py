"""Recorded workspaces: the ``egoloc-frames`` format (docs/frames.md) and a workspace over it.

A recording is a folder: ``meta.json`` (label space, field of view, place grid, optional free
map and lattice), ``poses.csv`` (``frame,x,y,heading_deg``: metres on the floor plane, heading
counter-clockwise from +x) and ``frames/<frame>.png`` (or ``.npy``), one single-channel 8- or
16-bit label image per pose. ``export`` writes one from a simulator workspace;
``RecordedWorkspace`` reads one and offers what the pipeline needs of a workspace (render, step,
free space), so datasets, training and episodes run on it unchanged.

Frames are what the robot perceives (a recording made with a segmentation network, or exported
with ``--noise``): no segmentation noise is added to them. Frames of another size are resized
to 256 x 256 px with nearest-neighbour interpolation.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
import os
import shutil
import tempfile

import cv2
import numpy as np

from egoloc import streams
from egoloc.fileio import ArtifactError, check_output_dir, read_config
from egoloc.labels import (ADE20K150, ADE20K150_OF, ADE20K150_SIZE, LABEL_ID, LABELS, MPCAT40,
                           MPCAT40_SIZE)
from egoloc.workspace.motion import MotionNoise, angle_gap, clearance_table, wrap_angle
from egoloc.workspace.render import Camera
from egoloc.workspace.world import RASTER_M, FreeSpace

FORMAT, VERSION = "egoloc-frames", 1
SIZE = 256                      # px: frames are resized to SIZE x SIZE
LABEL_SPACES = ("egoloc10", "ade20k150", "mpcat40")
TEST_EVERY = 5                  # a position whose hash is 0 modulo this is a test position
FREE_RADIUS_M = 0.25            # without a free map or lattice: free around each position
MAX_ALL_OTHER = 0.05            # the share of frames that may hold nothing but "other"


class FramesError(ArtifactError):
    """A recording that is malformed; the message is one line naming the file."""


def is_recording(name):
    """Whether ``name`` is a folder holding a recording's meta.json."""
    return os.path.isfile(os.path.join(str(name), "meta.json"))


def key(name):
    """A file-name-safe key of a workspace: a preset's name, or for a recording its folder's
    name and a hash of its absolute path (two recordings never share trained files)."""
    if not is_recording(name):
        return name
    path = os.path.abspath(name)
    return f"rec-{os.path.basename(path)}-{hashlib.sha256(path.encode()).hexdigest()[:8]}"


def open_recording(folder):
    """The RecordedWorkspace of ``folder``, read once while its files stay unchanged."""
    parts = [os.path.join(folder, p) for p in ("meta.json", "poses.csv", "frames")]
    stamp = tuple(os.stat(p).st_mtime_ns if os.path.exists(p) else 0 for p in parts)
    return _open(os.path.abspath(folder), stamp)


@functools.lru_cache(maxsize=8)
def _open(folder, stamp):
    return RecordedWorkspace(folder)


def label_table(labels):
    """(size,) uint8 lookup: source id -> egoloc label id, 255 for an id outside the space
    (a custom mapping lists its ids; egoloc10 / ade20k150 / mpcat40 cover 0..size-1)."""
    if isinstance(labels, dict):
        try:
            pairs = {int(k): v for k, v in labels.items()}
        except (TypeError, ValueError):
            raise FramesError("a custom label mapping's keys must be integer source ids, "
                              f"got {sorted(labels)[:5]}") from None
        bad = sorted({str(v) for v in pairs.values() if not isinstance(v, str)
                      or v not in LABEL_ID})
        if bad or not pairs or min(pairs) < 0 or max(pairs) > 65535:
            raise FramesError(f"a custom label mapping maps ids 0..65535 to egoloc labels "
                              f"({', '.join(LABELS)}); got {bad or sorted(pairs)[:5]}")
        table = np.full(max(pairs) + 1, 255, np.uint8)
        for k, v in pairs.items():
            table[k] = LABEL_ID[v]
        return table
    if labels == "egoloc10":
        return np.arange(len(LABELS), dtype=np.uint8)
    if labels in ("ade20k150", "mpcat40"):
        source, size = ((ADE20K150, ADE20K150_SIZE) if labels == "ade20k150"
                        else (MPCAT40, MPCAT40_SIZE))
        table = np.full(size, LABEL_ID["other"], np.uint8)
        for k, v in source.items():
            table[k] = LABEL_ID[v]
        return table
    raise FramesError(f"unknown label space {labels!r}; use one of {', '.join(LABEL_SPACES)} "
                      f"or an object mapping source ids to egoloc labels")


def _meta(folder):
    path = os.path.join(folder, "meta.json")
    meta = read_config(path, FramesError)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise FramesError(f"{path} is not an {FORMAT} header (needs \"format\": \"{FORMAT}\")")
    if meta.get("version") != VERSION:
        raise FramesError(f"{path} is {FORMAT} version {meta.get('version')!r}; this egoloc "
                          f"reads version {VERSION}")
    for field, lo, hi in (("hfov_deg", 1.0, 179.0), ("cell_m", 0.05, 100.0),
                          ("bin_deg", 1.0, 180.0)):
        v = meta.get(field)
        if not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise FramesError(f"{path}: {field} must be a number in {lo:g}..{hi:g}, got {v!r}")
    bins = 360 / meta["bin_deg"]
    if abs(bins - round(bins)) > 1e-9 or round(bins) % 2:
        raise FramesError(f"{path}: bin_deg must divide 360 into an even number of bins (the "
                          f"filter needs one), e.g. 30 or 45, got {meta['bin_deg']!r}")
    lattice = meta.get("lattice")
    if lattice is not None and not (isinstance(lattice, dict) and all(
            isinstance(lattice.get(k), (int, float)) and lattice[k] > 0
            for k in ("step_m", "bin_deg"))):
        raise FramesError(f"{path}: lattice must be {{\"step_m\": m > 0, \"bin_deg\": deg > 0}}, "
                          f"got {lattice!r}")
    meta["label_table"] = label_table(meta.get("labels"))
    return meta


def _poses(folder):
    """(names, (n, 3) poses with heading in radians) of poses.csv; one line per error."""
    path = os.path.join(folder, "poses.csv")
    names, rows = [], []
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header != ["frame", "x", "y", "heading_deg"]:
                raise FramesError(f"{path}: the header must be frame,x,y,heading_deg, got "
                                  f"{','.join(header or [])!r}")
            for line, row in enumerate(reader, start=2):
                try:
                    name, x, y, h = row
                    pose = (float(x), float(y), math.radians(float(h)))
                    if not all(map(math.isfinite, pose)) or not name or os.sep in name:
                        raise ValueError
                except ValueError:
                    raise FramesError(f"{path} line {line}: expected frame,x,y,heading_deg "
                                      f"(a name and three finite numbers), got "
                                      f"{','.join(row)!r}") from None
                names.append(name)
                rows.append(pose)
    except OSError as e:
        raise FramesError(f"{path}: {e.strerror}") from None
    if not rows:
        raise FramesError(f"{path} lists no poses")
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise FramesError(f"{path}: frame {dup!r} is listed twice")
    poses = np.array(rows)
    poses[:, 2] = wrap_angle(poses[:, 2])
    return names, poses


def _frame_files(folder, names):
    """{frame name: file path}; missing, extra and doubled frames are errors."""
    frames = os.path.join(folder, "frames")
    try:
        files = sorted(os.listdir(frames))
    except OSError as e:
        raise FramesError(f"{frames}: {e.strerror}") from None
    found = {}
    for f in files:
        stem, ext = os.path.splitext(f)
        if ext not in (".png", ".npy"):
            continue
        if stem in found:
            raise FramesError(f"{frames}: frame {stem!r} is there as both .png and .npy")
        found[stem] = os.path.join(frames, f)
    missing = [n for n in names if n not in found]
    extra = sorted(set(found) - set(names))
    for what, which in (("missing", missing), ("not in poses.csv", extra)):
        if which:
            raise FramesError(f"{frames}: {len(which)} frame(s) {what}: "
                              f"{', '.join(which[:5])}{' ...' if len(which) > 5 else ''}")
    return [found[n] for n in names]


def read_frame(path, table):
    """One frame as (SIZE, SIZE) uint8 egoloc labels; FramesError for a wrong dtype or shape
    or ids outside the label space."""
    if path.endswith(".npy"):
        try:
            img = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise FramesError(f"{path} is not a readable .npy array ({e})") from None
    else:
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FramesError(f"{path} is not a readable PNG")
    if img.dtype not in (np.uint8, np.uint16) or img.ndim != 2 or 0 in img.shape:
        raise FramesError(f"{path}: a frame is one channel of 8- or 16-bit label ids, got "
                          f"{img.dtype} of shape {img.shape}")
    ids = np.unique(img)
    unknown = ids[(ids >= len(table)) | (table[np.minimum(ids, len(table) - 1)] == 255)]
    if len(unknown):
        raise FramesError(f"{path}: label id(s) {', '.join(map(str, unknown[:8]))} are not in "
                          f"the recording's label space")
    labels = table[img]
    if labels.shape != (SIZE, SIZE):
        labels = cv2.resize(labels, (SIZE, SIZE), interpolation=cv2.INTER_NEAREST)
    return labels


def check_other(folder, names, all_other):
    """FramesError when more than MAX_ALL_OTHER of the frames (and more than one) hold nothing
    but "other": the mark of a wrong label space or of blank frames. A few such frames are
    real views (the simulator's camera right in front of a wardrobe sees nothing else)."""
    bad = [n for n, a in zip(names, all_other) if a]
    if len(bad) > max(1, MAX_ALL_OTHER * len(names)):
        raise FramesError(f"{folder}: {len(bad)} of {len(names)} frames hold nothing but "
                          f"\"other\" (first {bad[0]}); is meta.json's \"labels\" the space "
                          f"they were written in?")


class RecordedWorkspace(FreeSpace):
    """A recording as a workspace. ``render`` returns the recorded frame nearest the pose
    (within half a lattice step in x and y and half a lattice bin in heading, else
    ValueError); ``step`` turns, then drives to the recorded pose nearest the commanded
    result: where there is none within tolerance the drive is a collision and the robot stays
    where it turned (no actuation noise: the lattice quantises the motion). The filter models
    that quantisation by ``motion_noise``: the sd of a uniform error over a lattice bin and a
    lattice step beside the simulator's relative terms. Free space:
    the free map when the recording has one, else the 5 cm cells within half a lattice step
    (or FREE_RADIUS_M) of a recorded position."""

    def __init__(self, folder):
        self.folder = os.path.abspath(folder)
        self.name = key(self.folder)
        meta = _meta(folder)
        self.meta = meta
        self.frame_names, self.poses = _poses(folder)
        self._files = _frame_files(folder, self.frame_names)
        self._table = meta["label_table"]
        self.camera = Camera(SIZE, SIZE, float(meta["hfov_deg"]))
        self.place_grid = (float(meta["cell_m"]), float(meta["bin_deg"]))
        self.boxes, self.rooms = np.zeros((0, 7)), []
        lattice = meta.get("lattice")
        self.lattice = None if lattice is None else (float(lattice["step_m"]),
                                                     math.radians(lattice["bin_deg"]))
        # the filter's model of the lattice's quantisation: the sd of a uniform error over a
        # bin and over a step (width / sqrt 12) beside the simulator's relative terms
        self.motion_noise = MotionNoise() if lattice is None else MotionNoise(
            lattice["bin_deg"] / math.sqrt(12), 0.03, lattice["step_m"] / math.sqrt(12), 0.05)
        if "free_map" in meta:
            self._load_free_map(meta)
        else:
            self._free_from_positions()
        if abs(self.place_grid[0] / self.raster_res - round(self.place_grid[0] /
                                                            self.raster_res)) > 1e-6:
            raise FramesError(f"{folder}/meta.json: cell_m {self.place_grid[0]:g} must be a "
                              f"multiple of the free map's resolution {self.raster_res:g} m")
        self.clearance = clearance_table(self.free_map)
        pos = np.round(self.poses[:, :2], 6)
        self._positions, self._at = np.unique(pos, axis=0, return_inverse=True)
        self._at = self._at.ravel()
        from scipy.spatial import cKDTree
        self._tree = cKDTree(self._positions)

    def __repr__(self):
        return f"RecordedWorkspace({self.folder!r}, {len(self.poses)} frames)"

    @functools.cached_property
    def fingerprint(self):
        """SHA-256 hex of meta.json, poses.csv and each frame file's name, size and
        modification time: what the recording's datasets are keyed by (a frame rewritten in
        place changes it)."""
        h = hashlib.sha256()
        for name in ("meta.json", "poses.csv"):
            with open(os.path.join(self.folder, name), "rb") as f:
                h.update(f.read())
        for path in self._files:
            st = os.stat(path)
            h.update(f"{os.path.basename(path)}|{st.st_size}|{st.st_mtime_ns}|".encode())
        return h.hexdigest()

    def _load_free_map(self, meta):
        path = os.path.join(self.folder, str(meta["free_map"]))
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        origin, res = meta.get("free_origin"), meta.get("free_resolution_m")
        if img is None:
            raise FramesError(f"{path} (meta.json's free_map) is not a readable PNG")
        if not (isinstance(origin, list) and len(origin) == 2 and all(
                isinstance(v, (int, float)) for v in origin)) or not (
                isinstance(res, (int, float)) and res > 0):
            raise FramesError(f"{self.folder}/meta.json: a free_map needs free_origin [x0, y0] "
                              f"(m) and free_resolution_m > 0")
        self.free_map = np.ascontiguousarray(np.flipud(img > 127))   # row 0 is the top
        self.raster_origin, self.raster_res = (float(origin[0]), float(origin[1])), float(res)
        ny, nx = self.free_map.shape
        self.extent = (origin[0], origin[1], origin[0] + nx * res, origin[1] + ny * res)

    def _free_from_positions(self):
        reach = self.lattice[0] / 2 if self.lattice else FREE_RADIUS_M
        res = RASTER_M
        lo = np.floor((self.poses[:, :2].min(0) - reach) / res) * res
        hi = self.poses[:, :2].max(0) + reach
        nx, ny = (np.ceil((hi - lo) / res)).astype(int)
        iy, ix = np.indices((ny, nx))
        centres = np.column_stack([lo[0] + (ix.ravel() + 0.5) * res,
                                   lo[1] + (iy.ravel() + 0.5) * res])
        from scipy.spatial import cKDTree
        d, _ = cKDTree(self.poses[:, :2]).query(centres, p=np.inf)
        self.free_map = np.ascontiguousarray((d <= reach).reshape(ny, nx))
        self.raster_origin, self.raster_res = (float(lo[0]), float(lo[1])), res
        self.extent = (float(lo[0]), float(lo[1]), float(lo[0] + nx * res),
                       float(lo[1] + ny * res))

    def sample_free_poses(self, n, rng, batch=1024):
        """(n, 3) recorded poses drawn uniformly (with replacement); the first k are the same
        for every n >= k."""
        u = np.concatenate([rng.random(batch) for _ in range(-(-n // batch))] or [[]])[:n]
        return self.poses[np.minimum((u * len(self.poses)).astype(np.int64),
                                     len(self.poses) - 1)].copy()

    def nearest(self, pose, towards=None):
        """Index of the recorded pose nearest ``pose`` within the lattice's tolerance, or -1;
        of two headings equally near (a 45 deg turn from a bin centre lands on a bin edge),
        the one nearer to heading ``towards`` (the smaller turn), else the first recorded."""
        if self.lattice is None:
            raise ValueError(f"{self.folder} has no lattice in meta.json, so it cannot be "
                             f"rendered or driven in (datasets need none)")
        step, bin_rad = self.lattice
        d, i = self._tree.query(np.asarray(pose[:2], float), p=np.inf)
        if not d <= step / 2 + 1e-9:
            return -1
        frames = np.nonzero(self._at == i)[0]
        gap = lambda h: np.round(angle_gap(self.poses[frames, 2], h), 9)
        dh = gap(pose[2])
        tie = gap(towards) if towards is not None else np.zeros(len(frames))
        best = int(np.lexsort((tie, dh))[0])
        return int(frames[best]) if dh[best] <= bin_rad / 2 + 1e-9 else -1

    @functools.lru_cache(maxsize=512)
    def frame(self, index):
        """The labels (SIZE, SIZE) uint8 of recorded frame ``index`` (read-only)."""
        labels = read_frame(self._files[index], self._table)
        labels.flags.writeable = False
        return labels

    def render(self, x, y, theta):
        i = self.nearest((x, y, theta))
        if i < 0:
            step, bin_rad = self.lattice
            raise ValueError(f"no recorded frame within {step / 2:g} m and "
                             f"{math.degrees(bin_rad) / 2:g} deg of pose ({x:.3f}, {y:.3f}, "
                             f"{math.degrees(theta):.1f} deg) in {self.folder}")
        return self.frame(i).copy()

    def render_with_ids(self, x, y, theta):
        """The frame, and no box ids (a recording has none)."""
        return self.render(x, y, theta), None

    def render_many(self, poses, with_ids=False):
        views = np.stack([self.render(*p) for p in np.asarray(poses, float).reshape(-1, 3)])
        return (views, None) if with_ids else views

    def step(self, pose, action, rng=None):
        """Turn, then drive (see the class); ``rng`` unused. The turn goes to the recorded
        heading nearest the commanded one (not executed when there is none); the drive runs
        along that heading and arrives at the recorded pose nearest its end, unless its path
        meets an occupied cell of the free space first (``motion.free_run``) or no recorded
        pose is near its end: then it is a collision and the robot stays where it turned.
        info: the executed 'rotation' (rad) and 'forward' (m), and 'collided'."""
        from egoloc.workspace.motion import free_run
        r_deg, f_m = float(action[0]), float(action[1])
        if not (np.isfinite(r_deg) and np.isfinite(f_m) and f_m >= 0):
            raise ValueError(f"an action is (r deg, f m >= 0), both finite, got {action}")
        pose = np.asarray(pose, np.float64)
        turned = self.nearest((pose[0], pose[1], pose[2] + math.radians(r_deg)), pose[2])
        if turned < 0:
            return pose.copy(), {"rotation": 0.0, "forward": 0.0, "collided": f_m > 0}
        here = self.poses[turned].copy()
        rotation = float(wrap_angle(here[2] - pose[2] + math.pi) - math.pi)
        if f_m == 0:
            return here, {"rotation": rotation, "forward": 0.0, "collided": False}
        c, s = math.cos(here[2]), math.sin(here[2])
        x0, y0, inv_res, nx, ny = self.raster_grid
        clear = free_run(float(here[0]), float(here[1]), c, s, f_m, self.clearance, nx, ny,
                         x0, y0, inv_res) >= f_m - 1e-9
        arrived = self.nearest((here[0] + f_m * c, here[1] + f_m * s, here[2]), here[2])
        if not clear or arrived < 0:
            return here, {"rotation": rotation, "forward": 0.0, "collided": True}
        new = self.poses[arrived].copy()
        return new, {"rotation": rotation, "collided": False,
                     "forward": float(np.hypot(*(new[:2] - here[:2])))}

    def split(self):
        """(n,) bool, True for frames of test positions: the first 8 bytes of SHA-256 of the
        position written as "x,y" with 3 decimals (metres), taken modulo TEST_EVERY, are 0.
        Every heading of a position falls in the same split."""
        test = np.empty(len(self._positions), bool)
        for i, (x, y) in enumerate(self._positions):
            digest = hashlib.sha256(f"{x:.3f},{y:.3f}".encode()).digest()
            test[i] = int.from_bytes(digest[:8], "big") % TEST_EVERY == 0
        return test[self._at]


def lattice_poses(ws, step_m, bin_deg):
    """Poses of a lattice over a workspace's free space: positions at the centres of step_m
    squares from its lower-left corner that are free, every heading at a bin centre."""
    if not 0 < step_m <= 10 or not 0 < bin_deg <= 180 or abs(360 / bin_deg - round(
            360 / bin_deg)) > 1e-9:
        raise ValueError(f"a lattice needs a step in (0, 10] m and a bin dividing 360 deg, got "
                         f"{step_m:g} m and {bin_deg:g} deg")
    x0, y0, x1, y1 = ws.extent
    xs = x0 + (np.arange(int(round((x1 - x0) / step_m))) + 0.5) * step_m
    ys = y0 + (np.arange(int(round((y1 - y0) / step_m))) + 0.5) * step_m
    gx, gy = np.meshgrid(xs, ys)
    free = ws.is_free(gx.ravel(), gy.ravel())
    pos = np.column_stack([gx.ravel()[free], gy.ravel()[free]])
    heads = np.radians((np.arange(int(round(360 / bin_deg))) + 0.5) * bin_deg)
    return np.column_stack([np.repeat(pos, len(heads), axis=0),
                            np.tile(heads, len(pos))])


def export(ws, out, poses, noise=None, labels="egoloc10", lattice=None, seed=0, chunk=256,
           progress=True):
    """Write ``poses`` of simulator workspace ``ws`` as a recording in folder ``out`` (which
    must not exist): clean views, or perceived through ``noise`` (a SegmentationNoise, per-view
    randomness from ``seed``), in label space ``labels`` (egoloc10 or ade20k150), with the free
    map and the ``lattice`` (step m, bin deg) when given. The folder is built beside ``out``
    and renamed into place when complete, so a failure leaves nothing."""
    from tqdm import tqdm
    if labels not in ("egoloc10", "ade20k150"):
        raise ValueError(f"export writes labels egoloc10 or ade20k150, got {labels!r}")
    out = os.path.abspath(out)
    if os.path.exists(out):
        raise ArtifactError(f"{out} exists; export writes a new folder")
    check_output_dir(os.path.dirname(out), "parent folder of the recording")
    write_ids = (np.arange(len(LABELS), dtype=np.uint8) if labels == "egoloc10" else
                 np.array([ADE20K150_OF[n] for n in LABELS], np.uint8))
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.", dir=os.path.dirname(out))
    try:
        os.makedirs(os.path.join(tmp, "frames"))
        rng = streams.generator(seed, "export_noise")
        rows = []
        bar = tqdm(total=len(poses), desc=f"export {ws.name}", unit="view", disable=not progress)
        for a in range(0, len(poses), chunk):
            views, ids = ws.render_many(poses[a:a + chunk], with_ids=True)
            for k, (view, box_ids) in enumerate(zip(views, ids)):
                if noise is not None:
                    view = noise(view, rng, box_ids)
                name = f"{a + k:06d}"
                if not cv2.imwrite(os.path.join(tmp, "frames", name + ".png"), write_ids[view]):
                    raise OSError(f"cannot write frame {name} in {tmp}")
                x, y, th = poses[a + k]
                rows.append(f"{name},{x:.10g},{y:.10g},{math.degrees(th):.10g}")
            bar.update(len(views))
        bar.close()
        with open(os.path.join(tmp, "poses.csv"), "w") as f:
            f.write("frame,x,y,heading_deg\n" + "\n".join(rows) + "\n")
        cv2.imwrite(os.path.join(tmp, "free.png"),
                    np.flipud(ws.free_map).astype(np.uint8) * 255)
        meta = {"format": FORMAT, "version": VERSION, "labels": labels,
                "hfov_deg": ws.camera.hfov_deg, "cell_m": 2.0, "bin_deg": 30,
                "free_map": "free.png", "free_origin": list(map(float, ws.raster_origin)),
                "free_resolution_m": ws.raster_res,
                "source": {"workspace": ws.name, "noise_level": 0.0 if noise is None
                           else noise.level, "seed": seed}}
        if lattice is not None:
            meta["lattice"] = {"step_m": lattice[0], "bin_deg": lattice[1]}
        with open(os.path.join(tmp, "meta.json"), "w") as f:
            json.dump(meta, f, indent=2)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def main(ws_name, out, lattice_m=None, bin_deg=30.0, n_random=None, noise_level=0.0,
         labels="egoloc10", seed=0):
    """``egoloc export``: a lattice (default 0.5 m x 30 deg) or ``n_random`` random poses of
    simulator workspace ``ws_name`` as a recording in ``out``; one line on what was written."""
    from egoloc import workspace
    from egoloc.workspace import SegmentationNoise
    ws = workspace.load(ws_name)
    if isinstance(ws, RecordedWorkspace):
        raise ValueError(f"{ws_name} is a recording already; export reads a simulator preset")
    noise = SegmentationNoise(noise_level, seed) if noise_level else None
    if n_random is None:
        lattice = (0.5 if lattice_m is None else lattice_m, bin_deg)
        poses = lattice_poses(ws, *lattice)
    else:
        lattice, poses = None, ws.sample_free_poses(n_random, streams.generator(seed, "export_poses"))
    export(ws, out, poses, noise, labels, lattice, seed)
    what = (f"a {lattice[0]:g} m x {lattice[1]:g} deg lattice" if lattice else
            f"{len(poses)} random poses")
    return (f"wrote {out}: {len(poses)} {'perceived' if noise else 'clean'} frames of {ws_name} "
            f"({what}), labels {labels}")
