"""Joining a run (feswarm.kernel.joining): a process whose effective scenario differs from the
host's refuses to join and names the fields; equal scenarios join."""

from __future__ import annotations

import pytest

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import differing_fields, scenario_digest
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from tests.conftest import ROOT, client_session


@pytest.fixture(scope="module")
def formation():
    return load_scenario(resolve_scenario("formation"))


def test_equal_scenarios_have_equal_digests_and_no_differences(formation):
    again = load_scenario(resolve_scenario("formation"))
    assert scenario_digest(again) == scenario_digest(formation)
    assert differing_fields(again, formation) == []


def test_an_override_changes_the_digest_and_is_named(formation):
    longer = with_overrides(formation, duration=30.0, clock="realtime")
    assert scenario_digest(longer) != scenario_digest(formation)
    diff = differing_fields(formation, longer)
    assert len(diff) == 2
    assert diff[0].startswith("$.clock: 'lockstep' here, 'realtime' at the host")
    assert diff[1].startswith("$.duration_s: 25.0 here, 30.0 at the host")


def test_a_vehicle_is_named_by_its_id(formation):
    mpc_f2 = with_overrides(formation, controller="mpc")
    diff = differing_fields(formation, mpc_f2)
    assert diff == ["$.plant.controller: 'lqr' here, 'mpc' at the host"]


@pytest.mark.multiprocess
def test_an_agent_with_another_duration_refuses_to_join(swarm):
    """A plant started with ``--duration 5`` and an agent with ``--duration 3``: the agent
    exits with ExitStatus.CONFIG naming ``$.duration_s``, before its token is up (the plant
    never sees it and times out waiting, which it reports)."""
    swarm.router()
    swarm.spawn("plant", "plant", "--scenario", "formation", "--duration", "5",
                "--no-wait-monitor")
    swarm.spawn("agent-f1", "agent", "--scenario", "formation", "--id", "f1",
                "--duration", "3")
    assert swarm.wait("agent-f1", 60) == ExitStatus.CONFIG, swarm.logs()
    log = (swarm.workdir / "agent-f1.log").read_text()
    assert "$.duration_s: 3.0 here, 5.0 at the host" in log, log
    # A matching agent of the same run joins (its token counts for the plant).
    swarm.spawn("agent-f2", "agent", "--scenario", "formation", "--id", "f2",
                "--duration", "5")
    agents = Members()
    with client_session(swarm.endpoint) as session:
        sub = session.liveliness().declare_subscriber(wire.key_alive("formation", "agent"),
                                                      agents.on_sample, history=True)
        assert agents.wait_for(lambda alive: "f2" in alive, 60), swarm.logs()
        assert "f1" not in agents.current()
        sub.undeclare()
    assert "matches the host's" in (swarm.workdir / "agent-f2.log").read_text()


@pytest.mark.multiprocess
def test_a_forged_host_token_without_an_answer_is_refused(swarm, tmp_path):
    """A plant's liveliness token held by a session that answers no scenario query (a forged
    or broken host): the agent does not join unchecked; after the start-up timeout it exits
    with ExitStatus.CONFIG, saying why."""
    scenario = tmp_path / "short_timeout.toml"
    text = (ROOT / "deploy/scenarios/formation.toml").read_text()
    assert "[timing]" not in text
    scenario.write_text(text + "\n[timing]\nstartup_timeout_s = 3.0\n")
    swarm.router()
    with client_session(swarm.endpoint) as session:
        token = session.liveliness().declare_token(
            wire.key_token("formation", "plant", "fake", session))
        swarm.spawn("agent-f1", "agent", "--scenario", str(scenario), "--id", "f1")
        assert swarm.wait("agent-f1", 60) == ExitStatus.CONFIG, swarm.logs()
        token.undeclare()
    log = (swarm.workdir / "agent-f1.log").read_text()
    assert "did not answer its scenario" in log, log
