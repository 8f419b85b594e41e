"""``feswarm router``: the swarm's Zenoh router, a Python session in router mode.

No separate ``zenohd`` is needed. Every other process attaches to it as a client.
"""

from __future__ import annotations

import argparse
import logging
import threading

import zenoh

from feswarm.kernel.procargs import setup_logging, unwind_on_sigterm
from feswarm.kernel.session import add_zenoh_arguments, router_config

log = logging.getLogger("router")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(p, router=True)


def main(args: argparse.Namespace) -> int:
    setup_logging("router")
    unwind_on_sigterm()
    conf = router_config(args)
    with zenoh.open(conf) as session:
        log.info("router %s listening on %s", session.zid(),
                 ", ".join(args.listen) if args.listen else "the default or config endpoints")
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            log.info("router stopping")
    return 0
