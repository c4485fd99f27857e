"""Experiments: each writes ``runs/<name>/config.json``, ``metrics.json`` and its tables.

``common`` holds what they share; ``lab_rrpf`` / ``lab_planner`` the method's peers,
synthetic workloads, ablations and benchmarks; every other module is one experiment.
"""
