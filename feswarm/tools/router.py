"""feswarm router: the swarm's Zenoh router, a Python session in router mode.

No separate zenohd is needed. Every other process attaches to it as a client. Its lease
(``--lease-ms``, default 1000 ms) only sets how soon its clients see it gone when it hangs: a
killed router is seen at once. A router has no clock of its own, so it defaults to the
realtime lease; under a lockstep run on a crowded machine give it the lockstep one (10000),
as ``feswarm run`` does, or starvation can cut every client off it (the lockstep plant then
stops its clock until the router and every agent are back).

It is authenticated: its ``--zenoh-config`` holds a password dictionary and access control
(``feswarm keys`` writes one). An open router, on which anyone can send anything under any
name, needs ``--open``, said out loud on the command line.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import setup_logging, unwind_on_sigterm
from feswarm.kernel.session import (
    ZenohOptions,
    add_zenoh_arguments,
    open_router,
    router_config,
    router_kind,
)

log = logging.getLogger("router")

REFUSED = ("feswarm router: refusing to start an open router: {why}, so anyone who can reach "
           "it could send anything under any name. Give it credentials (`feswarm keys "
           "--scenario S --out DIR`, then `--zenoh-config DIR/router.json5`), or pass --open "
           "to run it open anyway.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(p, router=True)
    p.add_argument("--open", action="store_true",
                   help="run without authentication or access control: anyone who reaches "
                        "the router may send anything (default: refuse, unless "
                        "--zenoh-config holds a password dictionary)")


def main(args: argparse.Namespace) -> int:
    setup_logging("router")
    unwind_on_sigterm()
    opts = ZenohOptions.from_args(args)
    conf = router_config(opts)
    if router_kind(conf) == "open" and not args.open:
        why = ("its --zenoh-config holds no password dictionary "
               "(transport/auth/usrpwd/dictionary_file)" if opts.config_file
               else "no --zenoh-config with credentials was given")
        print(REFUSED.format(why=why), file=sys.stderr)
        return ExitStatus.CONFIG
    with open_router(conf) as session:
        log.info("router %s listening on %s (lease %d ms, %s)", session.zid(),
                 ", ".join(opts.endpoints) or "the default or config endpoints", opts.lease_ms,
                 router_kind(conf))
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            log.info("router stopping")
    return ExitStatus.SUCCESS  # Ctrl-C or SIGTERM is how a router ends
