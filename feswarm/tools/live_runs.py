"""Where the tools find a running ``feswarm run``: one small file per live run in the user's
own runtime folder.

Why. ``feswarm run`` listens on a free port and, unless ``--open``, makes fresh credentials
that live only as long as the run, in a private folder. ``feswarm ls``, ``echo``, ``hz``,
``view``, ``land``... given no endpoint would otherwise try the default port and wait for a
router that is not there. While it runs, ``feswarm run`` leaves ``run-<pid>.json`` here: its
swarm, scenario file, endpoint, results folder and the folder of its credentials (a path,
never a password: the credentials stay in their 0700 folder); it removes the file when it
ends, and a file whose process is gone (SIGKILL) is skipped and cleared by the next reader.

The folder is ``$FESWARM_RUNTIME_DIR``, else ``$XDG_RUNTIME_DIR/feswarm``, else
``<tmp>/feswarm-<uid>``; made 0700 and refused if another user owns it or others may write
in it (another user could then point this user's tools at their own router).
"""

from __future__ import annotations

import contextlib
import logging
import os
import stat
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import msgspec

log = logging.getLogger(__name__)

RUNTIME_ENV = "FESWARM_RUNTIME_DIR"


class LiveRun(msgspec.Struct, frozen=True, kw_only=True):
    """One running ``feswarm run``, as it announced itself."""

    pid: int
    swarm: str  # the scenario's name: the swarm's key prefix
    scenario: str  # the scenario file its processes load
    endpoint: str  # where its router listens
    out: str  # its results folder
    started_unix: float
    #: Its scenario override flags (``--duration 20``...), which its processes all got.
    overrides: list[str] = []
    #: The folder of its credentials (feswarm.tools.keys.Keys), None on an open router.
    keys: str | None = None


class RuntimeDirError(RuntimeError):
    """The runtime folder cannot be trusted (owner, mode): the message says which and why."""


def runtime_dir(env: Mapping[str, str] | None = None) -> Path:
    """This user's runtime folder for live runs (not created here)."""
    vars_ = os.environ if env is None else env
    if vars_.get(RUNTIME_ENV):
        return Path(vars_[RUNTIME_ENV])
    if vars_.get("XDG_RUNTIME_DIR"):
        return Path(vars_["XDG_RUNTIME_DIR"]) / "feswarm"
    return Path(tempfile.gettempdir()) / f"feswarm-{os.getuid()}"


def _trusted(folder: Path) -> Path:
    """``folder``, made 0700 if missing; RuntimeDirError unless this user owns it and no
    one else may write in it."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = folder.lstat()
    if not stat.S_ISDIR(st.st_mode):
        raise RuntimeDirError(f"{folder}: not a folder (a link or a file): not used for "
                              f"live runs; set {RUNTIME_ENV} to a folder of your own")
    if st.st_uid != os.getuid() or st.st_mode & 0o022:
        raise RuntimeDirError(f"{folder}: owned by uid {st.st_uid} with mode "
                              f"{stat.S_IMODE(st.st_mode):o}: another user could point your "
                              f"tools at their router; set {RUNTIME_ENV} to a folder of your own")
    return folder


def _file_of(folder: Path, pid: int) -> Path:
    return folder / f"run-{pid}.json"


@contextlib.contextmanager
def announced(run: LiveRun, env: Mapping[str, str] | None = None) -> Iterator[Path | None]:
    """``run`` findable by the tools while the block runs (its file's path; None, with a
    warning, when the runtime folder cannot be used: the run goes on, the tools then need
    ``--connect``)."""
    try:
        folder = _trusted(runtime_dir(env))
        path = _file_of(folder, run.pid)
        tmp = path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(msgspec.json.encode(run))
        tmp.replace(path)  # whole or absent, never half written, for a reader
    except (OSError, RuntimeDirError) as e:
        log.warning("the tools will not find this run by themselves (give them --connect "
                    "%s): %s", run.endpoint, e)
        yield None
        return
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone's process has that pid: not ours, but not gone either
    return True


def live_runs(env: Mapping[str, str] | None = None) -> list[LiveRun]:
    """The runs announced and still running, newest first. A file of a process that is
    gone is removed; one that does not decode is skipped (and named in the log)."""
    folder = runtime_dir(env)
    if not folder.is_dir():
        return []
    _trusted(folder)
    runs = []
    for path in folder.glob("run-*.json"):
        try:
            run = msgspec.json.decode(path.read_bytes(), type=LiveRun)
        except FileNotFoundError:
            continue  # ended while we looked
        except (OSError, msgspec.DecodeError, msgspec.ValidationError) as e:
            log.warning("%s: not a live run's file (%s): skipped", path, e)
            continue
        if _alive(run.pid):
            runs.append(run)
        else:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    return sorted(runs, key=lambda r: (r.started_unix, r.pid), reverse=True)
