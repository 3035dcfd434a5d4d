"""The installed packmj version (defined once, in pyproject.toml)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("packmj")
except PackageNotFoundError:  # a source tree on sys.path that was never installed
    __version__ = "0+unknown"
