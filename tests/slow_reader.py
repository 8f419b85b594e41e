"""A subscriber that reads one message per second: the fault of issue 12, row 9 (run as
``python -m tests.slow_reader KEYEXPR --connect ENDPOINT [--zenoh-config FILE]``).

Its channel holds one message, and a full zenoh-python FIFO channel holds up the session's
receive thread: the router's send queue to this client fills, as it does for a laptop on a
slow link, or for a reader that means harm. It prints "subscribed" once its subscriber is
declared, then the count of messages read every time it reads one."""

from __future__ import annotations

import argparse
import sys
import time

import zenoh

from feswarm.kernel.session import ZenohOptions, client_config, open_session

READ_EVERY_S = 1.0


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("keyexpr")
    p.add_argument("--connect", required=True)
    p.add_argument("--zenoh-config", default=None)
    args = p.parse_args()
    conf = client_config(ZenohOptions(endpoints=(args.connect,),
                                      config_file=args.zenoh_config))
    with open_session(conf) as session:
        sub = session.declare_subscriber(args.keyexpr, zenoh.handlers.FifoChannel(1))
        print("subscribed", flush=True)
        read = 0
        while True:
            sub.recv()
            read += 1
            print(read, flush=True)
            time.sleep(READ_EVERY_S)  # the fault itself: a reader this slow


if __name__ == "__main__":
    sys.exit(main())
