"""prs3: open control architecture and operator console for 3-PRS parallel manipulators."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("prs3")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"

__all__ = ["__version__"]
