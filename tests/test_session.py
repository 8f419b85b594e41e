"""The Zenoh config builder (feswarm.kernel.session): what it sets for a few option sets, how
it rejects bad ones, and that an open waiting for an absent router lets Ctrl-C through."""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading

import pytest

from feswarm.kernel.session import (
    DEFAULT_ENDPOINT,
    KEEP_ALIVE,
    LEASE_MS,
    ZenohOptions,
    add_zenoh_arguments,
    client_config,
    interruptible,
    open_session,
    router_config,
    settings,
)
from tests.conftest import ROOT, free_port

SECURE_F1 = ROOT / "deploy" / "zenoh" / "secure" / "clients" / "f1.json5"


def get(conf, path: str):
    return json.loads(conf.get_json(path))


def test_a_default_client_waits_for_the_default_router_with_the_short_lease():
    conf = client_config(ZenohOptions())
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert get(conf, "connect/timeout_ms") == -1
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "transport/link/tx/lease") == LEASE_MS == 1000
    assert get(conf, "transport/link/tx/keep_alive") == KEEP_ALIVE == 4
    # A blocked message waits 6 leases, never less than Zenoh's own 5 s.
    assert get(conf, "transport/link/tx/queue/congestion_control/block/wait_before_close") \
        == 6_000_000
    lockstep = client_config(ZenohOptions(lease_ms=10_000))
    assert get(lockstep, "transport/link/tx/queue/congestion_control/block/wait_before_close") \
        == 60_000_000


def test_a_router_listens_on_every_endpoint_and_sets_no_connect_timeout():
    opts = ZenohOptions(endpoints=["tcp/0.0.0.0:7447", "tcp/[::]:7448"], lease_ms=500,
                        multicast_scouting=True)
    assert opts.endpoints == ("tcp/0.0.0.0:7447", "tcp/[::]:7448")  # a list becomes a tuple
    assert settings(opts, "router") == {
        "mode": "router", "listen/endpoints": ["tcp/0.0.0.0:7447", "tcp/[::]:7448"],
        "scouting/multicast/enabled": True, "transport/link/tx/lease": 500,
        "transport/link/tx/keep_alive": KEEP_ALIVE,
        "transport/link/tx/queue/congestion_control/block/wait_before_close": 5_000_000,
        "transport/link/tx/queue/size/data_high": 16}
    conf = router_config(opts)
    assert get(conf, "listen/endpoints") == ["tcp/0.0.0.0:7447", "tcp/[::]:7448"]
    assert get(conf, "transport/link/tx/lease") == 500


def test_a_config_file_keeps_its_own_settings_and_endpoints_unless_given():
    file_auth = get(client_config(ZenohOptions(config_file=str(SECURE_F1))),
                    "transport/auth/usrpwd")
    assert file_auth["user"] == "f1" and file_auth["password"]
    # No endpoint given: the file's (none in the client files), not the default.
    assert "connect/endpoints" not in settings(ZenohOptions(config_file=str(SECURE_F1)),
                                               "client")
    conf = client_config(ZenohOptions(endpoints=("tcp/10.0.0.1:7447",),
                                      config_file=str(SECURE_F1), connect_timeout_ms=3000))
    assert get(conf, "connect/endpoints") == ["tcp/10.0.0.1:7447"]
    assert get(conf, "connect/timeout_ms") == 3000
    assert get(conf, "transport/auth/usrpwd") == file_auth


@pytest.mark.parametrize("kwargs, field", [
    ({"lease_ms": 50}, "lease_ms"),
    ({"keep_alive": 0}, "keep_alive"),
    ({"connect_timeout_ms": -2}, "connect_timeout_ms"),
    ({"endpoints": "tcp/127.0.0.1:7447"}, "endpoints"),  # a string, not a sequence of them
    ({"endpoints": ("",)}, "endpoints"),
])
def test_bad_options_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"ZenohOptions\.{field}:"):
        ZenohOptions(**kwargs)


def test_a_mode_that_is_neither_client_nor_router_is_refused():
    with pytest.raises(ValueError, match="mode: 'peer'"):
        settings(ZenohOptions(), "peer")


def parse(router: bool, *argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p, router=router)
    return p.parse_args(argv)


def test_the_cli_flags_map_onto_the_options():
    assert ZenohOptions.from_args(parse(False)) == ZenohOptions()
    assert ZenohOptions.from_args(parse(
        False, "--connect", "tcp/a:1", "--connect", "tcp/b:2", "--lease-ms", "5000",
        "--zenoh-config", "x.json5", "--multicast-scouting")) == ZenohOptions(
            endpoints=("tcp/a:1", "tcp/b:2"), lease_ms=5000, config_file="x.json5",
            multicast_scouting=True)
    assert ZenohOptions.from_args(parse(True, "--listen", "tcp/0.0.0.0:7447")).endpoints == (
        "tcp/0.0.0.0:7447",)


def test_a_too_short_lease_on_the_command_line_names_the_flag(capsys):
    with pytest.raises(SystemExit):
        parse(False, "--lease-ms", "50")
    assert "--lease-ms: 50 ms is too short" in capsys.readouterr().err


def test_interruptible_returns_the_value_and_raises_what_the_call_raised():
    assert interruptible(max, 3, 4) == 4
    with pytest.raises(SystemExit, match="gone"):
        interruptible(lambda: (_ for _ in ()).throw(SystemExit("gone")))


# Without the helper thread the open would block the signal too, and a timeout by signal
# with it: the thread method ends the hung test.
@pytest.mark.timeout(60, method="thread")
def test_ctrl_c_gets_through_an_open_that_waits_for_an_absent_router():
    """zenoh.open of a client with no router waits forever inside Rust, where a signal
    handler cannot run; on the helper thread the Ctrl-C reaches the caller."""
    conf = client_config(ZenohOptions(endpoints=(f"tcp/127.0.0.1:{free_port()}",)))
    # Python's own Ctrl-C handler, whatever an earlier test in this process left installed
    # (a CI run of the whole suite once saw the SIGINT go unanswered here for 60 s).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            open_session(conf)
    finally:
        timer.cancel()
        if previous is not None:  # None: a handler installed outside Python
            signal.signal(signal.SIGINT, previous)


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_rust_log_shows_zenohs_own_log_on_stderr():
    """What the README promises for diagnosing Zenoh itself: RUST_LOG brings its log to the
    process' output (standard output, so into each process' log file under `feswarm
    run`), and without it Zenoh says nothing."""
    import subprocess
    import sys

    code = ("from feswarm.kernel.session import open_session, router_config, ZenohOptions; "
            f"open_session(router_config(ZenohOptions(endpoints=('tcp/127.0.0.1:{free_port()}',"
            ")))).close()")
    without = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    for env, shown in (({**without, "RUST_LOG": "zenoh=info"}, True), (without, False)):
        res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        assert ("zenoh::net::runtime" in res.stdout) is shown, res.stdout
