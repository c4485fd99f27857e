"""Shared fixtures: preset workspaces built once, Numba kernels compiled once per session."""
import numpy as np
import pytest

from egoloc import workspace


@pytest.fixture(scope="session")
def presets():
    """All five preset workspaces, by name."""
    return {name: workspace.load(name) for name in workspace.PRESETS}


@pytest.fixture(scope="session")
def ws801(presets):
    ws = presets["ws801"]
    ws.render(*ws.sample_free_poses(1, np.random.default_rng(0))[0])   # compile the renderer
    return ws
