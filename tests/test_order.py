"""Bounded trust in a stream's counter (feswarm.kernel.order): a real stream in order, with
resends and lies mixed in, loses at most one message per lie, and never a resend."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from feswarm.kernel.order import KEEP, CounterOrder, Verdict

LIMIT = 10_000

#: A real stream: increasing counters, as one publisher sends them.
real_streams = st.lists(st.integers(0, 50), min_size=1, max_size=60).map(
    lambda steps: [sum(steps[:i + 1]) + i for i in range(len(steps))])


@given(real_streams)
def test_a_stream_in_order_is_accepted_whole_and_its_resends_are_not(stream):
    order = CounterOrder(LIMIT)
    assert all(order.admit(v) is Verdict.NEW for v in stream)
    assert order.admit(stream[-1]) is Verdict.DUPLICATE
    for v in {*stream[-KEEP:-1], *stream[:-1][:1]}:  # sent again: kept, or older than those
        assert order.admit(v) is Verdict.STALE


@given(real_streams, st.data())
def test_each_lie_costs_at_most_one_real_message(stream, data):
    n_lies = data.draw(st.integers(1, 3 * KEEP))  # more lies in a row than are kept, too
    lies = data.draw(st.lists(st.integers(0, 2**62), min_size=n_lies, max_size=n_lies))
    at = data.draw(st.integers(0, len(stream)))  # where the lies come, in a row
    order = CounterOrder(LIMIT)
    verdicts = {}
    for v in stream[:at]:
        verdicts[v] = order.admit(v)
    for v in lies:
        order.admit(v)
    for v in stream[at:]:
        verdicts[v] = order.admit(v)
    lost = [v for v in stream if not verdicts[v].accepted]
    assert all(verdicts[v] is Verdict.NEW for v in stream[:at])
    assert len(lost) <= n_lies
    if len(stream[at:]) > n_lies:
        assert order.last == stream[-1]  # the real stream has taken over again


def test_a_lie_beyond_the_limit_is_refused_and_changes_nothing():
    order = CounterOrder(LIMIT)
    order.admit(5)
    assert order.admit(2**62) is Verdict.BEYOND
    assert order.accepted == (5,) and order.admit(6) is Verdict.NEW


def test_a_value_inside_a_jump_undoes_the_jump():
    order = CounterOrder(LIMIT)
    for v in (1, 2, 900):
        order.admit(v)
    assert order.admit(3) is Verdict.BACK
    assert order.accepted == (1, 2, 3)
    assert order.admit(900) is Verdict.NEW  # the jump, if real, is taken again as it comes
