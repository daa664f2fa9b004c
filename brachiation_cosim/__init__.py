"""brachiation-cosim: a three-link brachiation robot as an FMU, its controllers and analysis."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("brachiation-cosim")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
