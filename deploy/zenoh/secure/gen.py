#!/usr/bin/env python3
"""Write this folder's development set of secure Zenoh configs (new random passwords): the
router's (user/password authentication, access control denying by default), its TLS
variant, the password dictionary and one client config per process, for the vehicles of
deploy/scenarios/. Paths inside are relative to the repository root.

    python deploy/zenoh/secure/gen.py                  # this folder, new passwords
    python deploy/zenoh/secure/gen.py --tls-only [--tls-host 10.0.0.1]   # test certificates

A thin wrapper: the users and rules are feswarm.kernel.credentials', the files
feswarm.tools.keys' (``feswarm keys --scenario S --out DIR [--tls]`` makes a set for one
swarm anywhere, which is what to use before flying). ``feswarm run`` needs none of this: it
makes fresh credentials for every run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from feswarm.kernel import credentials
from feswarm.tools.keys import json5_text, make_tls, write_keys

HERE = Path(__file__).resolve().parent
REL = "deploy/zenoh/secure"  # as the processes see this folder: from the repository root
#: The vehicles of deploy/scenarios/ (formation, then coverage).
DEFAULT_UAVS = ["m1", "m2", "f1", "f2", "f3", "c1", "c2", "c3", "c4"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--uavs", nargs="+", default=DEFAULT_UAVS, help="vehicle ids (agents)")
    p.add_argument("--out", type=Path, default=HERE, help="directory to write (default: here)")
    p.add_argument("--tls-only", action="store_true",
                   help="only make TLS certificates (in OUT/tls), keep the passwords")
    p.add_argument("--tls-host", action="append", default=[],
                   help="extra name or address of the router in its certificate")
    args = p.parse_args()
    if args.tls_only:
        make_tls(args.out / "tls", args.tls_host)
        print(f"wrote {args.out / 'tls'}: ca.pem, router.pem, router.key (and ca.key)")
        return 0
    seen_as = REL if args.out.resolve() == HERE else None
    keys = write_keys(args.out, args.uavs, seen_as=seen_as, listen=["tcp/0.0.0.0:7447"],
                      tls=True)
    base = Path(seen_as) if seen_as else keys.root
    # router.json5 listens on tcp/ (no certificate needed), router-tls.json5 on tls/; the
    # clients carry the CA for tls/ links either way (tcp/ links ignore it).
    for name, scheme, tls in (
            ("router.json5", "tcp", None),
            ("router-tls.json5", "tls", credentials.TlsFiles(
                cert=str(base / "tls" / "router.pem"), key=str(base / "tls" / "router.key")))):
        router = credentials.router_settings(args.uavs, str(base / "credentials.txt"),
                                             listen=[f"{scheme}/0.0.0.0:7447"], tls=tls)
        (keys.root / name).write_text(json5_text(router, (
            f"The swarm's router on {scheme}/ (feswarm router --zenoh-config {REL}/{name}),\n"
            "written by gen.py (feswarm.kernel.credentials): edit the generator, not this.\n"
            "Certificates for tls/: gen.py --tls-only. Run from the repository root.")))
    print(f"wrote {keys.root}: router.json5, router-tls.json5, credentials.txt, clients/ "
          f"({len(credentials.users_of(args.uavs))} users)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
