"""``feswarm keys --scenario S --out DIR [--tls]``: a swarm's credentials, for several
machines and compose: one user and password per process, the router's password dictionary
and access control (feswarm.kernel.credentials), and with ``--tls`` test-grade certificates
(a CA and a router certificate it signs, made with ``openssl``).

    DIR/router.json5          the router: dictionary, ACL (deny by default), [certificate]
    DIR/credentials.txt       the password dictionary (the router's only)
    DIR/clients/<user>.json5  one per process: its user and password, [the CA]
    DIR/agents/<id>.json5     the agents' files again, alone: for a host of agents only
    DIR/tls/                  with --tls: ca.pem (every client), router.pem, router.key

Every file is readable by its owner only (0600, the folders 0700): copy to each machine
the files of the processes it runs, and nothing else. ``feswarm run`` makes such a set
afresh for every run in a private temporary folder (``fresh_keys``) and removes it at the
end; ``feswarm run --keys DIR`` uses one made here instead, so that others can join.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from feswarm.kernel import credentials
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import add_scenario_arguments, scenario_from_args

PORT = 7447


@dataclass(frozen=True)
class Keys:
    """A folder of credentials as ``write_keys`` lays it out."""

    root: Path

    @property
    def router(self) -> Path:
        return self.root / "router.json5"

    def client(self, user: str) -> Path:
        return self.root / "clients" / f"{user}.json5"

    def missing(self, users: Sequence[str]) -> list[str]:
        """The users of ``users`` this folder has no client file for (and "router" if it
        has no router config)."""
        lost = [] if self.router.is_file() else ["router"]
        return lost + [u for u in users if not self.client(u).is_file()]


def new_passwords(users: Sequence[str]) -> dict[str, str]:
    return {u: secrets.token_urlsafe(18) for u in users}


def _private(path: Path, text: str) -> None:
    """``text`` into ``path``, readable by its owner only from the first byte on."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    path.chmod(0o600)  # an existing file keeps its mode through O_CREAT


def json5_text(value: dict[str, object], header: str) -> str:
    """A config as JSON (which is JSON5), under a comment saying what it is."""
    return "".join(f"// {line}\n" for line in header.splitlines()) + json.dumps(
        value, indent=2) + "\n"


def write_keys(out: Path, ids: Sequence[str], *, seen_as: str | None = None,
               connect: Sequence[str] = (), listen: Sequence[str] = (),
               tls: bool = False, passwords: dict[str, str] | None = None) -> Keys:
    """A swarm's credentials for vehicles ``ids`` into ``out`` (made 0700). ``seen_as``:
    where the processes will find ``out`` (a container's mount point; default: ``out``
    itself, absolute). ``connect``/``listen``: the endpoints written into the clients' and
    the router's configs (their command lines can override them). ``tls``: the router
    presents ``out/tls/router.pem`` (made by ``make_tls``) and clients check it against
    ``out/tls/ca.pem``."""
    out = out.resolve()
    users = credentials.users_of(ids)
    passwords = passwords or new_passwords(users)
    (out / "clients").mkdir(parents=True, exist_ok=True, mode=0o700)
    out.chmod(0o700)
    (out / "clients").chmod(0o700)
    base = Path(seen_as) if seen_as else out
    ca = str(base / "tls" / "ca.pem") if tls else None
    router_tls = (credentials.TlsFiles(cert=str(base / "tls" / "router.pem"),
                                       key=str(base / "tls" / "router.key")) if tls else None)
    _private(out / "credentials.txt", credentials.dictionary_text(passwords))
    router = credentials.router_settings(ids, str(base / "credentials.txt"), listen=listen,
                                         tls=router_tls)
    _private(out / "router.json5", json5_text(router, (
        "The swarm's router: feswarm router --zenoh-config router.json5 [--listen ENDPOINT].\n"
        "Written by feswarm keys (feswarm.kernel.credentials): every process presents a user\n"
        "and password of credentials.txt; the router allows only what access_control grants.")))
    (out / "agents").mkdir(exist_ok=True, mode=0o700)
    (out / "agents").chmod(0o700)
    for user in users:
        text = json5_text(
            credentials.client_settings(user, passwords[user], connect=connect, ca=ca),
            f"{user}'s credentials: --zenoh-config clients/{user}.json5 (its owner only).")
        _private(out / "clients" / f"{user}.json5", text)
        if user in ids:  # the agents' alone, for a host (a container) that runs only agents
            _private(out / "agents" / f"{user}.json5", text)
    return Keys(out)


@contextlib.contextmanager
def fresh_keys(ids: Sequence[str]) -> Iterator[Keys]:
    """A new set of credentials for one run, in a private (0700) temporary folder outside
    any results folder, removed when the block ends, whichever way (an exception, Ctrl-C,
    SIGTERM unwound as one; only a SIGKILL leaves it, in the system's temporary folder)."""
    root = Path(tempfile.mkdtemp(prefix="feswarm-keys-"))  # 0700 by mkdtemp
    try:
        yield write_keys(root, ids)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def make_tls(out: Path, hosts: Sequence[str]) -> None:
    """A CA and a router certificate it signs, into ``out``: SANs localhost, 127.0.0.1 and
    ``hosts``. Test grade: RSA 2048, a year, the CA's key beside it (keep it off the
    vehicles' machines)."""
    if shutil.which("openssl") is None:
        raise RuntimeError("openssl not found: cannot make TLS certificates")
    out.mkdir(parents=True, exist_ok=True, mode=0o700)
    sans = ["DNS:localhost", "IP:127.0.0.1"] + [
        (f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}") for h in hosts]

    def run(*cmd: str) -> None:
        subprocess.run(["openssl", *cmd], check=True, cwd=out, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "365", "-subj",
        "/CN=feswarm test CA", "-keyout", "ca.key", "-out", "ca.pem")
    run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=feswarm-router",
        "-keyout", "router.key", "-out", "router.csr")
    (out / "router.ext").write_text(f"subjectAltName={','.join(sans)}\n"
                                    "basicConstraints=CA:FALSE\n"
                                    "keyUsage=digitalSignature,keyEncipherment\n"
                                    "extendedKeyUsage=serverAuth\n")
    run("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-days", "365", "-extfile", "router.ext", "-out", "router.pem")
    for f in ("router.csr", "router.ext", "ca.srl"):
        (out / f).unlink(missing_ok=True)
    for f in ("ca.key", "router.key"):
        (out / f).chmod(0o600)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--out", required=True, type=Path, help="folder to write (made 0700)")
    p.add_argument("--ids", nargs="+", metavar="ID",
                   help="the vehicles' ids (default: the scenario's)")
    p.add_argument("--tls", action="store_true",
                   help="TLS between hosts: test certificates (openssl) in OUT/tls, the "
                        "router listening on tls/, clients checking its certificate")
    p.add_argument("--tls-host", action="append", default=[], metavar="NAME_OR_IP",
                   help="a name or address clients reach the router by, for its "
                        "certificate (repeatable; localhost and 127.0.0.1 always)")
    p.add_argument("--router", metavar="HOST",
                   help="the router's address, written into every client's config "
                        "(default: none; give --connect on each command line)")
    p.add_argument("--seen-as", metavar="PATH",
                   help="where the processes find OUT (a container's mount point, e.g. "
                        "/keys; default OUT itself)")


def main(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    ids = list(args.ids or sc.ids)
    scheme = "tls" if args.tls else "tcp"
    connect = [f"{scheme}/{args.router}:{PORT}"] if args.router else []
    hosts = [*args.tls_host, *([args.router] if args.router else [])]
    try:
        if args.tls:
            make_tls(args.out / "tls", hosts)
        keys = write_keys(args.out, ids, seen_as=args.seen_as, connect=connect,
                          listen=[f"{scheme}/0.0.0.0:{PORT}"], tls=args.tls)
    except (RuntimeError, ValueError, subprocess.CalledProcessError, OSError) as e:
        print(f"feswarm keys: {e}", file=sys.stderr)
        return ExitStatus.CONFIG
    users = credentials.users_of(ids)
    print(f"wrote {keys.root}: router.json5, credentials.txt, clients/ ({len(users)} users: "
          f"{', '.join(users)}){', tls/' if args.tls else ''}")
    print(f"router:  feswarm router --zenoh-config {keys.router}")
    print(f"a process: feswarm agent --scenario {sc.name} --id {ids[0]} --zenoh-config "
          f"{keys.client(ids[0])}" + ("" if connect else f" --connect {scheme}/ROUTER:{PORT}"))
    return ExitStatus.SUCCESS
