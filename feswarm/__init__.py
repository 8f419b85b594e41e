"""feswarm: a Zenoh-based distributed runtime for Feedback Equilibrium Seeking on quadcopter
swarms."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("feswarm")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
