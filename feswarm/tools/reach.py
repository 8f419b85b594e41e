"""How a tool reaches the swarm: the endpoint it is given, else the newest running
``feswarm run`` (feswarm.tools.live_runs), else the default endpoint; and it never waits
more than ``REACH_S`` for a router.

A tool on a live run takes that run's endpoint and, on an authenticated run, the client
config of its own user from the run's credentials (``observer`` for ``ls``, ``echo``,
``hz``, ``view``; ``operator`` for ``land``, ``swap``, ``estop``): so ``feswarm ls`` beside
``feswarm run formation`` needs no flag at all. A tool given ``--connect`` or
``--zenoh-config`` uses only what it is given.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from collections.abc import Mapping
from pathlib import Path

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.exits import Unreachable
from feswarm.kernel.procargs import OVERRIDES
from feswarm.kernel.scenario import ScenarioError
from feswarm.kernel.session import DEFAULT_ENDPOINT, ZenohOptions, open_client
from feswarm.tools.keys import Keys
from feswarm.tools.live_runs import LiveRun, live_runs, runtime_dir

log = logging.getLogger(__name__)

REACH_S = 5.0  # a tool says it found no router after this long, rather than wait on


@dataclasses.dataclass(frozen=True)
class Reach:
    """Where a tool connects: its options, the live run they come from (None: given, or
    the default), and what was tried, in words, for the error when nothing answers."""

    opts: ZenohOptions
    run: LiveRun | None
    tried: str


def given(args: argparse.Namespace) -> bool:
    """Whether the command line names the router (``--connect`` or ``--zenoh-config``)."""
    return bool(getattr(args, "connect", None) or getattr(args, "zenoh_config", None))


def live_scenario(args: argparse.Namespace, env: Mapping[str, str] | None = None
                  ) -> argparse.Namespace:
    """``args``, or, without ``--scenario``, ``args`` with the newest live run's scenario
    file and its overrides (those the command line does not give itself); ScenarioError
    naming ``--scenario`` when there is none to take."""
    if args.scenario is not None:
        return args
    runs = live_runs(env)
    if not runs:
        raise ScenarioError(f"`--scenario`: not given, and no `feswarm run` is running to "
                            f"take it from (none in {runtime_dir(env)})")
    run, taken = runs[0], dict(vars(args), scenario=runs[0].scenario)
    for flag, value in zip(run.overrides[::2], run.overrides[1::2], strict=True):
        name = flag.removeprefix("--")
        if name in OVERRIDES and taken.get(name) is None:
            taken[name] = OVERRIDES[name](value)
    log.info("scenario %s of the running swarm `%s` (feswarm run, pid %d)%s", run.scenario,
             run.swarm, run.pid, f", with {' '.join(run.overrides)}" if run.overrides else "")
    return argparse.Namespace(**taken)


def reach(args: argparse.Namespace, user: str, *, swarm: str | None = None,
          env: Mapping[str, str] | None = None, base: ZenohOptions | None = None) -> Reach:
    """Where ``user``'s tool connects (see the module's docstring); ``swarm``: only a live
    run of this swarm will do (None or "*": any); ``base``: the options to start from
    (default: those of the command line's flags)."""
    base = dataclasses.replace(ZenohOptions.from_args(args) if base is None else base,
                               connect_timeout_ms=int(REACH_S * 1000))
    if given(args):
        where = ", ".join(base.endpoints) or f"the endpoints of {base.config_file}"
        return Reach(base, None, f"no router answered at {where} within {REACH_S:.0f} s")
    runs = [r for r in live_runs(env) if swarm in (None, "*") or r.swarm == swarm]
    if runs:
        run = runs[0]
        config = str(Keys(Path(run.keys)).client(user)) if run.keys else None
        opts = dataclasses.replace(base, endpoints=(run.endpoint,), config_file=config)
        return Reach(opts, run, f"the running swarm `{run.swarm}` (feswarm run, pid "
                                f"{run.pid}) did not answer at {run.endpoint} within "
                                f"{REACH_S:.0f} s")
    which = "" if swarm in (None, "*") else f" of swarm `{swarm}`"
    return Reach(dataclasses.replace(base, endpoints=(DEFAULT_ENDPOINT,)), None,
                 f"no `feswarm run`{which} is running (none in {runtime_dir(env)}) and no "
                 f"router answered at {DEFAULT_ENDPOINT} within {REACH_S:.0f} s: start one, "
                 f"or give --connect ENDPOINT")


def swarm_of_key(keyexpr: str) -> str | None:
    """The swarm a key expression of the swarm's keys names (``fes/v1/<swarm>/...``), or
    None (a wildcard there, or another key): which live run a tool on it wants."""
    parts = keyexpr.split("/")
    prefix = wire.PREFIX.split("/")
    if len(parts) > len(prefix) and parts[:len(prefix)] == prefix:
        swarm = parts[len(prefix)]
        return None if "*" in swarm or "$" in swarm else swarm
    return None


def open_tool(args: argparse.Namespace, user: str, *, swarm: str | None = None,
              env: Mapping[str, str] | None = None,
              base: ZenohOptions | None = None) -> zenoh.Session:
    """A client session for ``user``'s tool (``reach``); Unreachable, saying what was tried,
    when no router answers within REACH_S."""
    return connect(reach(args, user, swarm=swarm, env=env, base=base))


def connect(where: Reach) -> zenoh.Session:
    """A client session where ``reach`` says; Unreachable when no router answers."""
    if where.run is not None:
        log.info("found the running swarm `%s` (feswarm run, pid %d, results in %s) at %s",
                 where.run.swarm, where.run.pid, where.run.out, where.run.endpoint)
    try:
        return open_client(where.opts)
    except zenoh.ZError as e:
        log.debug("zenoh: %s", e)
        raise Unreachable(where.tried) from None
