"""Which token loss the monitor dates as a kill's or a pause's (feswarm.monitor.fault_record):
on the run's clock, from the fault's time less END_LAG_S on, and a pause's no later than its
end plus PAUSE_END_LAG_S."""

import logging

from feswarm.kernel import wire
from feswarm.monitor.fault_record import END_LAG_S, PAUSE_END_LAG_S, FaultRecord


def fault(kind: str, begin_t: float, end_t: float | None) -> wire.Fault:
    return wire.Fault(sender="run", seq=1, t=begin_t, index=0, kind=kind,
                      spec=f"{kind}:f1@{begin_t}", target="f1", begin_t=begin_t, end_t=end_t)


def test_a_loss_after_a_pause_ended_is_not_the_pauses():
    """The replayed faulted run: f1 paused from t = 0.5 to 0.515 (lockstep's clock stood
    still), then a router cut at t = 1 took every token, f1's among them."""
    record = FaultRecord({"f1", "f2"}, wire.Rejects(logging.getLogger("test")))
    events = [(1.0, "f1", False)]
    assert record.loss(fault("pause", 0.5, 0.515), events) == (None, None)
    # Within the pause (its lease ran out), or dated by a frame that lags: the pause's.
    assert record.loss(fault("pause", 0.5, 1.5), events)[1] == 1.0
    assert record.loss(fault("pause", 0.5, 1.0 - PAUSE_END_LAG_S), events)[1] == 1.0
    # A pause that has not ended yet, and a kill: any later loss is theirs.
    assert record.loss(fault("pause", 0.5, None), events)[1] == 1.0
    assert record.loss(fault("kill", 0.5, None), events)[1] == 1.0
    # Before the fault (less the lag): not its loss.
    assert record.loss(fault("kill", 1.0 + END_LAG_S + 0.01, None), events) == (None, None)
