"""Run feswarm in a process whose USB bus holds stand-in Crazyradios (tests/crazyradio_usb.py)
on the air of another process (tests/fake_crazyflie.py ``Air``)::

    python -m tests.radio_shim --air 127.0.0.1:PORT [--dongles N] -- bridge --crazyflies F ...
    python -m tests.radio_shim --air 127.0.0.1:PORT --probe radio://0/80/2M/E7E7E7E701

The fake devices are installed (``usb.core.find`` patched, which cflib's
``cflib.drivers.crazyradio._find_devices`` calls when a dongle is first opened) before
anything imports cflib's drivers, then ``feswarm.cli.main`` runs with the arguments after
``--``: the bridge's ``radio://N/CHANNEL/2M/ADDRESS`` links go through cflib's real radio
driver to the air. ``--probe URI`` instead connects one cflib Crazyflie to URI, prints
``URI: connected`` (or ``URI: failed: why``) and exits 0 (1): a check of the set-up.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading


def parse_air(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"--air: HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def probe(uri: str, timeout_s: float) -> int:
    import cflib.crtp
    from cflib.crazyflie import Crazyflie

    cflib.crtp.init_drivers()
    done, why = threading.Event(), []
    cf = Crazyflie(rw_cache=tempfile.mkdtemp(prefix="radio-shim-"))
    cf.fully_connected.add_callback(lambda u: done.set())
    cf.connection_failed.add_callback(lambda u, msg: (why.append(msg), done.set()))
    cf.open_link(uri)
    ok = done.wait(timeout_s) and not why
    print(f"{uri}: connected" if ok else f"{uri}: failed: {why[0] if why else 'timeout'}",
          flush=True)
    cf.close_link()
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ours, rest = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (
        argv, [])
    ap = argparse.ArgumentParser(prog="python -m tests.radio_shim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--air", type=parse_air, required=True, help="the air's HOST:PORT")
    ap.add_argument("--dongles", type=int, default=1, help="fake Crazyradios (default 1)")
    ap.add_argument("--probe", metavar="URI", help="connect to URI and exit, no feswarm")
    ap.add_argument("--timeout", type=float, default=20.0, help="--probe's timeout, s")
    args = ap.parse_args(ours)
    if args.dongles < 1:
        ap.error("--dongles: at least 1")
    if not args.probe and not rest:
        ap.error("feswarm's arguments after --, or --probe URI")

    from tests.crazyradio_usb import install

    install(args.air, args.dongles)
    if args.probe:
        return probe(args.probe, args.timeout)
    from feswarm.cli import main as feswarm_main

    return feswarm_main(rest)


if __name__ == "__main__":
    sys.exit(main())
