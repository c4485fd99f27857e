"""The one table of random streams: every generator egoloc draws from comes from here.

``generator(seed, name, *index)`` is ``np.random.default_rng([seed, STREAMS[name],
len(index), *index])``: the run's seed, the component's own id, then its indices (split,
block, episode). NumPy's seed sequences ignore trailing zeros (``default_rng([s, 1, 0])``
draws what ``default_rng([s, 1])`` does, and ``default_rng(0)`` what ``default_rng([0, 0])``
does), so the index count sits before the indices: two different (name, index) keys never
give the same stream, and no component shares a stream with another for any seed.

Outside the table: the presets' apartments are drawn from their own layout seeds
(``egoloc.workspace.layout``: part of the world, not of a run); the speed scripts
(``egoloc/bench/speed_*.py``) seed their own workloads from ids 1000 and up, apart from
the table's, since they time old trees that have no table; library generators (torch's, scikit-learn's ``random_state``, the Numba
kernel of ``egoloc.bench.lab_planner.synthetic_words``) take the run's seed.
"""
import numpy as np

STREAMS = {
    # datasets (egoloc.dataset); index: split (0 train, 1 test) [, block]
    "dataset_poses": 1,          # the free poses of a split
    "dataset_resample": 2,       # poses redrawn where the raster finds no place
    "dataset_noise": 3,          # the per-view segmentation noise of a block of views
    # the simulator's segmentation noise (egoloc.workspace.noise)
    "noise_objects": 4,          # which objects are misread persistently, and as what
    "noise_views": 5,            # per-view draws when the caller gives no generator
    "export_noise": 14,          # per-view noise of a perceived recording (egoloc export)
    "export_poses": 15,          # random poses of a recording
    # the classifiers
    "histogram_fit": 16,         # the logistic regression's minibatch shuffles
    # the robot
    "filter": 6,                 # the particle filter's scatter, motion noise, resampling
    "planner": 7,                # exploration
    "planner_ties": 8,           # index: episode; ties between the best actions
    # experiments (egoloc.experiments); index: episode, or none
    "train_starts": 10, "test_starts": 11, "val_starts": 12, "check_starts": 13,
    "train_episode": 20, "test_episode": 30, "longterm": 40, "fixed_choice": 41,
    "bench_starts": 50, "bench_episode": 51, "val_episode": 60, "check_episode": 61, "bootstrap": 62,
    "kidnap": 70,
    # the soak (egoloc.experiments.soak); index: 0 warm-up, 1 the soak; probe: its episode
    "soak": 72, "soak_probe": 73, "soak_env": 74,
    # egoloc planner-choice: the validation episodes that choose a planner and those that
    # test the chosen one (apart from every other experiment's)
    "choice_starts": 75, "choice_episode": 76, "confirm_starts": 77, "confirm_episode": 78,
    # the Bayes filter's temperature in Table 1 (egoloc.experiments.table1_temperature):
    # validation views apart from every episode's, and their segmentation noise
    "temperature_views": 64, "temperature_noise": 65,
    "headroom_rollout": 71,      # index: episode, decision, rollout; the oracle's what-ifs
    # benchmarks and pictures (egoloc.bench: bench, lab_*; egoloc.experiments.demo)
    "bench_views": 52,           # index: which view set; poses of the component timings
    "bench_view_noise": 53,      # index: which view set; their segmentation noise
    "bench_warmup": 54,          # the compile warm-up episodes
    "bench_synthetic": 55,       # index: which benchmark; synthetic episodes, items, queries
    "demo": 63,                  # index: 0 poses, 1 noise
}


def generator(seed, name, *index):
    """The generator of stream ``name`` (a key of STREAMS) for ``seed`` and ``index``."""
    if name not in STREAMS:
        raise ValueError(f"unknown random stream {name!r}; streams are {', '.join(STREAMS)}")
    return np.random.default_rng([int(seed), STREAMS[name], len(index), *map(int, index)])
