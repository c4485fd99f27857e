"""The layout's promises: light modules stay light, and the interfaces are real Protocols."""
import subprocess
import sys

import numpy as np
import pytest

from egoloc.classifiers import Classifier
from egoloc.experiments.policy_study import BlindPlanner, GapRecorder
from egoloc.planners import FixedAction
from egoloc.gcn import GCNClassifier, GCNConfig
from egoloc.histogram import HistogramClassifier
from egoloc.planners import NNQPlanner, Planner

LIGHT = ("egoloc", "egoloc.labels", "egoloc.scene_graph", "egoloc.places", "egoloc.rrpf",
         "egoloc.planners", "egoloc.histogram", "egoloc.classifiers", "egoloc.episode",
         "egoloc.workspace.motion")
HEAVY = ("torch", "sklearn", "cv2", "matplotlib", "egoloc.workspace.render", "egoloc.gcn")


@pytest.mark.parametrize("module", LIGHT)
def test_light_modules_import_no_torch_sklearn_or_renderer(module):
    code = (f"import sys, {module}; "
            f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "", f"{module} pulled in {out}"


def test_the_lazy_package_still_offers_its_submodules():
    code = "import egoloc; print(egoloc.workspace.load('ws806').name, len(egoloc.LABELS))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["ws806", "10"]


def test_both_classifiers_are_classifiers(synthetic_places):
    maps, y = synthetic_places
    hist = HistogramClassifier(6).fit(maps, y)
    gcn = GCNClassifier(GCNConfig(6, epochs=1), progress=False).fit(maps, y)
    for clf in (hist, gcn):
        assert isinstance(clf, Classifier)
        assert clf.scores(maps[0]).shape == (6,)
    assert not isinstance(NNQPlanner(2, 20), Classifier)


def test_nnql_and_the_fixed_policies_are_planners():
    nnq = NNQPlanner(3, 20, seed=0)
    policies = [nnq, FixedAction(2), BlindPlanner(nnq), GapRecorder(nnq)]
    assert all(isinstance(p, Planner) for p in policies)
    state = np.arange(20, 0, -1.0)
    assert FixedAction(2).act(state, 10 ** 6, greedy=True) == 2
    assert not isinstance(HistogramClassifier(3), Planner)
