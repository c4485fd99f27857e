"""``make bench``: side-by-side component benchmarks, written to ``runs/bench/``.

Every figure is measured in this one process after a warm-up call (compile time is reported
apart): renderer views/s (one thread), segmentation noise, parses/s, single-view GCN
inference against a plain torch forward of the same model, histogram scoring, the particle
filter's full update against its NumPy peer, and planner queries against brute force.
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass

import numpy as np

from egoloc.experiments import write_json, write_text


@dataclass(frozen=True)
class BenchConfig:
    workspace: str = "ws801"
    n_views: int = 500
    n_train_views: int = 4000      # training set of the benchmarked classifiers
    planner_sizes: tuple = (100, 10_000, 1_000_000)
    seed: int = 0


def _per_call(fn, items, repeats=3):
    """Best over ``repeats`` rounds of the mean seconds per call of fn over items."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for x in items:
            fn(x)
        best = min(best, (time.perf_counter() - t0) / len(items))
    return best


def components(cfg):
    """Dict of measured component figures."""
    import torch

    from egoloc import planner, rrpf, workspace
    from egoloc.gcn import GCNClassifier, GCNConfig, collate, reciprocal_ranks
    from egoloc.histogram import HistogramClassifier
    from egoloc.places import GridPlaces
    from egoloc.scene_graph import parse
    from egoloc.workspace import SegmentationNoise

    out = {}
    t0 = time.perf_counter()
    ws = workspace.load(cfg.workspace)
    places = GridPlaces(ws)
    poses = ws.sample_free_poses(cfg.n_views, np.random.default_rng(cfg.seed))
    ws.render(*poses[0])
    out["render_compile_s"] = time.perf_counter() - t0
    out["render_views_per_s"] = 1.0 / _per_call(lambda p: ws.render(*p), poses)
    views, ids = ws.render_many(poses, True)
    noise = SegmentationNoise()
    rng = np.random.default_rng(1)
    out["noise_ms_per_view"] = 1e3 * _per_call(lambda k: noise(views[k], rng, ids[k]),
                                               range(len(views)))
    noisy = [noise(v, rng, i) for v, i in zip(views, ids)]
    out["parses_per_s"] = 1.0 / _per_call(parse, noisy)
    maps = [parse(v) for v in noisy]
    out["nodes_per_map"] = float(np.mean([m.n_nodes for m in maps]))

    train_poses = ws.sample_free_poses(cfg.n_train_views, np.random.default_rng(cfg.seed + 1))
    tv, ti = ws.render_many(train_poses, True)
    train_maps = [parse(noise(v, rng, i)) for v, i in zip(tv, ti)]
    y = places.classify(train_poses)
    gcn = GCNClassifier(GCNConfig(places.n_classes, epochs=1), progress=False).fit(train_maps, y)
    out["gcn_fast_ms_per_view"] = 1e3 * _per_call(gcn.scores, maps)
    with torch.no_grad():
        torch_one = lambda m: gcn.model_(*collate([m]))
        out["gcn_torch_ms_per_view"] = 1e3 * _per_call(torch_one, maps)
    out["gcn_torch_over_fast"] = out["gcn_torch_ms_per_view"] / out["gcn_fast_ms_per_view"]
    out["reciprocal_ranks_ms"] = 1e3 * _per_call(reciprocal_ranks,
                                                 [gcn.scores(m) for m in maps[:100]])
    hist = HistogramClassifier(places.n_classes).fit(train_maps, y)
    out["histogram_ms_per_view"] = 1e3 * _per_call(hist.scores, maps)

    out["rrpf"] = rrpf.benchmark_update(seed=cfg.seed, ws_name=cfg.workspace)
    out["planner"] = planner.benchmark_queries(cfg.planner_sizes, seed=cfg.seed)
    return out


def summary_markdown(c):
    pf = c["rrpf"]
    rows = [
        ("renderer (one thread)", f"{c['render_views_per_s']:.0f} views/s",
         f"compile / cache load {c['render_compile_s']:.1f} s"),
        ("segmentation noise", f"{c['noise_ms_per_view']:.2f} ms/view", "simulator side"),
        ("scene parsing", f"{c['parses_per_s']:.0f} parses/s",
         f"{c['nodes_per_map']:.1f} nodes per map"),
        ("GCN single view (numpy fast path)", f"{c['gcn_fast_ms_per_view']:.3f} ms/view",
         f"plain torch forward {c['gcn_torch_ms_per_view']:.3f} ms: "
         f"{c['gcn_torch_over_fast']:.1f}x slower"),
        ("reciprocal ranks", f"{c['reciprocal_ranks_ms']:.3f} ms", ""),
        ("histogram single view", f"{c['histogram_ms_per_view']:.3f} ms/view", ""),
        (f"RRPF full update, {pf['n_particles']} particles",
         f"{pf['numba_median_us']:.0f} us median ({pf['numba_best_us']:.0f} best)",
         f"NumPy peer {pf['numpy_median_us']:.0f} us: {pf['numpy_over_numba']:.1f}x slower"),
    ]
    for p in c["planner"]:
        rows.append((f"planner Q(s,a), {p['size']:,} triplets",
                     f"{p['index_us_per_query']:.1f} us ({p['index_us_q_values']:.0f} us all actions)",
                     f"brute force {p['brute_us_per_query']:.1f} us"))
    lines = ["| component | measured | side by side |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c_} |" for a, b, c_ in rows]
    return "\n".join(lines)


def run(cfg=BenchConfig(), out="runs/bench"):
    t0 = time.perf_counter()
    comp = components(cfg)
    comp["wall_seconds"] = time.perf_counter() - t0
    write_json(os.path.join(out, "config.json"), asdict(cfg))
    write_json(os.path.join(out, "summary.json"), {"components": comp})
    md = ("# egoloc benchmarks\n\nOne process, warm kernels, this machine "
          f"({os.cpu_count()} cores).\n\n" + summary_markdown(comp) + "\n")
    write_text(os.path.join(out, "summary.md"), md)
    return md


def main(argv=None):
    print(run())
