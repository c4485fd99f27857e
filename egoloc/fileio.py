"""Atomic file writing: write to a temporary file beside the target, then rename onto it."""
import os
from contextlib import contextmanager


@contextmanager
def atomic(path, suffix=""):
    """Yield a temporary path ``path.tmp<suffix>`` (suffix for writers that insist on an
    extension, like np.savez) that replaces ``path`` when the block succeeds."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{suffix}"
    yield tmp
    os.replace(tmp, path)
