"""feswarm: a Zenoh-based distributed runtime for Feedback Equilibrium Seeking on quadcopter
swarms."""


def __getattr__(name: str) -> str:
    # importlib.metadata costs a few hundred ms at import (email, zipfile): every agent process
    # imports this package, and only `feswarm --version` needs the version.
    if name != "__version__":
        raise AttributeError(f"module 'feswarm' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("feswarm")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "0+unknown"
