"""egoloc: active self-localization from coarse egocentric topological maps.

Importing the package loads only the label vocabulary; ``egoloc.workspace`` and
``egoloc.places`` load on first use. Where Gymnasium is installed, it also registers the
environment ``egoloc/ActiveLocalization-v0`` (``egoloc.env``, loaded by ``gymnasium.make``).
"""
import importlib

from egoloc.labels import LABEL_ID, LABELS

__all__ = ["LABELS", "LABEL_ID", "ENV_ID", "workspace", "places"]
ENV_ID = "egoloc/ActiveLocalization-v0"


def _register_env():
    try:
        import gymnasium
    except ImportError:                  # the env is an extra: pip install 'egoloc[rl]'
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="egoloc.env:ActiveLocalizationEnv")


_register_env()


def __getattr__(name):
    if name in ("workspace", "places"):
        return importlib.import_module(f"egoloc.{name}")
    raise AttributeError(f"module 'egoloc' has no attribute {name!r}")
