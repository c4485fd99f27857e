"""``egoloc speedup``: the wall time of ``egoloc reproduce`` from nothing on each backend.

Each backend runs the same ``egoloc reproduce`` (``--quick``: the smoke version) as a child
process in an empty working folder of its own, so it builds every dataset, classifier and
planner: ``--jobs 1`` (in one process), the default (one worker per core) and a 2-worker Dask
``LocalCluster`` started here (its workers share the folder, as on a cluster's shared
filesystem). Numba's cache is warmed first by an untimed quick run of one preset, so the
times are run time, not compile time. Writes, atomically, speedup.json and speedup.md (wall
seconds, each backend's time over ``--jobs 1``'s, and whether ``metrics.json`` and
``episodes.csv`` are byte-identical across backends) and each backend's log.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time

from egoloc.fileio import write_json, write_text

BACKENDS = ("jobs 1", "default", "dask 2 workers")
COMPARED = ("metrics.json", "episodes.csv")
WARM_UP = ("--quick", "--workspaces", "ws806", "--jobs", "1")


def _reproduce(folder, args, log):
    """Wall seconds of ``egoloc reproduce ARGS`` run in ``folder``; its output goes to ``log``."""
    t0 = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.run([sys.executable, "-m", "egoloc", "reproduce", *args], cwd=folder,
                            stdout=f, stderr=subprocess.STDOUT).returncode
    if rc:
        raise RuntimeError(f"egoloc reproduce {' '.join(args)} failed (exit {rc}); see {log}")
    return time.perf_counter() - t0


def _backend_args(name, folder):
    """(reproduce arguments, Dask cluster or None) of a backend, its workers in ``folder``."""
    if name == "jobs 1":
        return ["--jobs", "1"], None
    if name == "default":
        return [], None
    from distributed import LocalCluster
    here = os.getcwd()
    os.chdir(folder)                       # the workers start in (and keep) this folder
    try:
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    finally:
        os.chdir(here)
    return ["--scheduler", cluster.scheduler_address], cluster


def _digest(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def markdown(result):
    """speedup.md's text from speedup.json's content."""
    serial = result["wall_seconds"]["jobs 1"]
    presets = result.get("workspaces")
    command = "egoloc reproduce" + (" --quick" if result["quick"] else "") + (
        f" --workspaces {','.join(presets)}" if presets else "")
    lines = [f"# Wall time of `{command}` from nothing ({result['cores']} cores)\n",
             "| backend | wall (s) | / `--jobs 1` |", "|---|---|---|"]
    for name, seconds in result["wall_seconds"].items():
        lines.append(f"| {name} | {seconds:.1f} | {seconds / serial:.2f} |")
    same = "byte-identical" if result["identical"] else "NOT identical"
    lines.append(f"\n{', '.join(COMPARED)}: {same} across the backends. Numba's cache was "
                 f"warmed before ({result['warm_up_seconds']:.0f} s, untimed).\n")
    return "\n".join(lines)


def main(quick=False, out="runs/speedup", workspaces=None):
    """``egoloc speedup``: time the backends one after another (``workspaces``: reproduce
    only these presets); returns speedup.md's text."""
    from egoloc import workspace
    from egoloc.jobs import cores
    for name in workspaces or ():          # unknown names fail here, not in a child
        workspace.load(name)
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ValueError("the Dask backend needs Dask's distributed engine: "
                         "pip install 'egoloc[dask]'") from None
    args = (["--quick"] if quick else []) + (["--workspaces", ",".join(workspaces)]
                                              if workspaces else [])
    os.makedirs(out, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="egoloc-speedup-") as tmp:
        warm = os.path.join(tmp, "warm-up")
        os.makedirs(warm)
        warm_s = _reproduce(warm, list(WARM_UP), os.path.join(out, "warm-up.log"))
        wall, digests = {}, {}
        for name in BACKENDS:
            folder = os.path.join(tmp, name.replace(" ", "-"))
            os.makedirs(folder)
            extra, cluster = _backend_args(name, folder)
            try:
                wall[name] = _reproduce(folder, args + extra,
                                        os.path.join(out, name.replace(" ", "-") + ".log"))
            finally:
                if cluster is not None:
                    cluster.close()
            table = os.path.join(folder, "runs", "table1-quick" if quick else "table1")
            digests[name] = [_digest(os.path.join(table, f)) for f in COMPARED]
            shutil.copy(os.path.join(table, "timing.json"),
                        os.path.join(out, name.replace(" ", "-") + "-timing.json"))
    result = {"quick": quick, "workspaces": list(workspaces or ()), "cores": cores(), "warm_up_seconds": warm_s,
              "wall_seconds": wall, "identical": len({tuple(d) for d in digests.values()}) == 1,
              "sha256": digests}
    write_json(os.path.join(out, "speedup.json"), result)
    text = markdown(result)
    write_text(os.path.join(out, "speedup.md"), text)
    return text
