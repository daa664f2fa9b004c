"""brachiation-cosim: a three-link brachiation robot as an FMU, its controllers and analysis.

The public API is flat (``import brachiation_cosim as bc``): :func:`run_simulation`,
:func:`build_fmu`, :func:`analyze`, :func:`capture_limits` (in :mod:`brachiation_cosim.api`),
and ``__version__``. They import their machinery on first use, so ``import brachiation_cosim``
stays cheap.
"""

from importlib.metadata import PackageNotFoundError, version

from .api import RunOutcome, analyze, build_fmu, capture_limits, run_simulation

try:
    __version__ = version("brachiation-cosim")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = [
    "RunOutcome", "__version__", "analyze", "build_fmu", "capture_limits", "run_simulation",
]
