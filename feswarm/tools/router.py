"""feswarm router: the swarm's Zenoh router, a Python session in router mode.

No separate zenohd is needed. Every other process attaches to it as a client. Its lease
(``--lease-ms``, default 1000 ms) only sets how soon its clients see it gone when it hangs: a
killed router is seen at once. A router has no clock of its own, so it defaults to the
realtime lease; under a lockstep run on a crowded machine give it the lockstep one (10000),
as ``feswarm run`` does, or starvation can cut every client off it (the lockstep plant then
stops its clock until the router and every agent are back).
"""

from __future__ import annotations

import argparse
import logging
import threading

from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import setup_logging, unwind_on_sigterm
from feswarm.kernel.session import ZenohOptions, add_zenoh_arguments, open_session, router_config

log = logging.getLogger("router")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(p, router=True)


def main(args: argparse.Namespace) -> int:
    setup_logging("router")
    unwind_on_sigterm()
    opts = ZenohOptions.from_args(args)
    with open_session(router_config(opts)) as session:
        log.info("router %s listening on %s (lease %d ms)", session.zid(),
                 ", ".join(opts.endpoints) or "the default or config endpoints", opts.lease_ms)
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            log.info("router stopping")
    return ExitStatus.SUCCESS  # Ctrl-C or SIGTERM is how a router ends
