"""egoloc: active self-localization from coarse egocentric topological maps.

Importing the package loads only the label vocabulary; ``egoloc.workspace`` and
``egoloc.places`` load on first use. Where Gymnasium is installed, it also registers the
environment ``egoloc/ActiveLocalization-v0`` (``egoloc.env``, loaded by ``gymnasium.make``).
Imported before NumPy (as the ``egoloc`` program and its workers are), it pins OpenBLAS's
kernel (``_pin_blas_kernel``).
"""
import importlib
import os
import platform
import sys

BLAS_KERNEL = "Haswell"     # OpenBLAS's AVX2 + FMA kernels


def _pin_blas_kernel():
    """Set OPENBLAS_CORETYPE to BLAS_KERNEL on an x86-64 CPU with AVX2 and FMA, unless it is
    set or NumPy is loaded already. OpenBLAS picks its kernels by CPU (SkylakeX on Intel
    AVX-512, Haswell on this project's AMD machine), and they round the classifier's float32
    products differently, which sends a long walk elsewhere (docs/long-walks.md). Returns
    whether it set it."""
    if "OPENBLAS_CORETYPE" in os.environ or "numpy" in sys.modules \
            or platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f
                          if line.startswith("flags")), [])
    except OSError:                      # not Linux
        return False
    if not {"avx2", "fma"} <= set(flags):
        return False
    os.environ["OPENBLAS_CORETYPE"] = BLAS_KERNEL
    return True


_pin_blas_kernel()

from egoloc.labels import LABEL_ID, LABELS  # noqa: E402  (after the pin: it loads NumPy)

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
