"""The Bayes filter's temperature in Table 1 (``Table1Config.filter == "bayes"``).

The Bayesian particle filter (``egoloc.bayes.BayesPF``) reads a view's measurement as
softmax(scores / T) of the classifier's scores. Per (workspace, classifier), T is fit by the
negative log-likelihood of the true class (``fusion.fit_temperature``) on validation views
(those whose true class the classifier can score at all, ``fitted_views``):
``n_temperature_views`` views (None: as many as the classifier's test split,
``n_test_views``) rendered at free poses of stream ``temperature_views``, with the episodes'
segmentation noise drawn from stream ``temperature_noise``, parsed and classified as a robot's
view is. Never the test episodes' views and never the datasets' test split: no other stream
is drawn from and no dataset is read (tests/test_table1_bayes.py).

``temperature_job`` fits it once and records it as JSON beside the run's planners
(``temperature_path``); a record of the same settings and classifier is reused.
"""
from __future__ import annotations

import time

import numpy as np

from egoloc.experiments.common import planner_path, start_poses, stream
from egoloc.fileio import write_json

# the Table1Config fields the temperature is fit with (n_temperature_views resolved)
TEMPERATURE_SETTINGS = ("n_temperature_views", "seed", "noise_level", "cell_m", "bin_deg")
VIEW_BLOCK = 256                     # views rendered and perceived together
FIT_VERSION = 1                      # bump when the fit changes what it gives


def temperature_path(table1_dir, ws_name, clf_name):
    """Where Table 1 records the Bayes filter's temperature of (workspace, classifier)."""
    return planner_path(table1_dir, ws_name, clf_name).removesuffix(".npz") + "-temperature.json"


def n_temperature_views(cfg):
    """The number of validation views of the fit (``n_temperature_views``, else
    ``n_test_views``)."""
    return cfg.n_temperature_views if cfg.n_temperature_views is not None else cfg.n_test_views


def validation_views(robot, cfg):
    """(scores (n, K), true classes (n,)) of ``robot``'s classifier on the n validation views:
    poses of stream ``temperature_views``, segmentation noise from stream
    ``temperature_noise`` (view after view, as the robot's noise model draws it), parsed."""
    from egoloc.scene_graph import parse
    n = n_temperature_views(cfg)
    poses = start_poses(robot.ws, n, cfg.seed, "temperature_views")
    rng = stream(cfg.seed, "temperature_noise")
    scores = []
    for a in range(0, n, VIEW_BLOCK):
        views, ids = robot.ws.render_many(poses[a:a + VIEW_BLOCK], True)
        if robot.noise is not None:
            views = robot.noise.many(views, rng, ids)
        scores += [robot.classifier.scores(parse(v)) for v in views]
    return np.array(scores, np.float64), robot.places.classify(poses)


def temperature_job(cfg, ws_name, clf_name, runs_root, out, rebuild=True):
    """Fit the Bayes filter's temperature of one (workspace, classifier) on the validation
    views (``validation_views``) and record it; returns (the record, its seconds). A record
    of the same settings and classifier is reused; a damaged one is announced and refit (an
    error without ``rebuild``)."""
    from dataclasses import replace
    from egoloc.experiments.fusion import fit_temperature, fitted_views, log_softmax
    from egoloc.experiments.table1_cells import reused_record, robot_of
    robot = robot_of(replace(cfg, filter="rrpf", n_particles=1), ws_name, clf_name, runs_root)
    expect = temperature_expect(cfg, robot.classifier)
    path = temperature_path(out, ws_name, clf_name)
    reused = reused_record(path, expect, "Bayes filter temperature", ws_name, clf_name,
                           rebuild, field="temperature")
    if reused:
        return reused
    t0 = time.perf_counter()
    scores, truth = validation_views(robot, cfg)
    keep = fitted_views(scores, truth)
    t = fit_temperature(scores[keep], truth[keep])
    logp = log_softmax(scores[keep], t)[np.arange(int(keep.sum())), truth[keep]]
    record = {**expect, "workspace": ws_name, "classifier": clf_name, "temperature": t,
              "nll": -float(np.mean(logp)), "n_views": int(keep.sum()),
              "n_unseen": int(np.sum((truth >= 0) & ~keep)),
              "val_top1": 100.0 * float(np.mean(np.argmax(scores[keep], axis=1) == truth[keep])),
              "seconds": time.perf_counter() - t0}
    write_json(path, record)
    return record, {"workspace": ws_name, "classifier": clf_name,
                    "train_seconds": record["seconds"]}


def temperature_expect(cfg, clf):
    """What a saved temperature must agree with: the classifier and the fit's settings."""
    settings = {k: getattr(cfg, k) for k in TEMPERATURE_SETTINGS}
    settings["n_temperature_views"] = n_temperature_views(cfg)
    return {"classifier_checksum": clf.checksum_, "settings": settings,
            "fit_version": FIT_VERSION}


def temperature_of(cfg, ws_name, clf_name, runs_root, table1_dir, rebuild=True):
    """The temperature of (workspace, classifier) for the Bayes robot of the Table 1 run in
    ``table1_dir`` (fit first when not yet recorded there)."""
    if table1_dir is None:
        raise ValueError("the Bayes filter's robot needs its Table 1 folder (its temperature)")
    return float(temperature_job(cfg, ws_name, clf_name, runs_root, table1_dir,
                                 rebuild)[0]["temperature"])
