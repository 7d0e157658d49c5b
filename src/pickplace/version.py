"""The installed package's version (a bottom-layer module, so any layer may import it)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pickplace")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"
