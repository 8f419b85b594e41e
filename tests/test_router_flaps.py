"""feswarm.kernel.router_flaps: what a consumer took, held until the router is known to
have stayed. Times are given, not read: each case is the same run on any machine."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from feswarm.kernel.router_flaps import RETURN_S, ROUTER_GRACE_S, RouterFlaps

G = ROUTER_GRACE_S


def test_what_is_held_comes_out_after_the_grace_in_the_order_taken():
    f: RouterFlaps[str] = RouterFlaps()
    f.add(0.0, "frame 1")
    f.add(0.0, "f3 gone", key="f3", alive=False)
    f.add(0.1, "frame 2")
    assert f.release(G - 0.01, True) == []
    assert f.release(G, True) == ["frame 1", "f3 gone"]
    assert f.release(G + 0.1, True) == ["frame 2"]


def test_the_tokens_a_routers_loss_took_and_gave_back_are_not_let_through():
    f: RouterFlaps[str] = RouterFlaps()
    f.add(0.0, "frame 200")
    f.add(0.0, "f1 gone", key="f1", alive=False)
    f.add(0.0, "f2 gone", key="f2", alive=False)
    assert f.release(0.1, False) == []  # the router found gone within the grace
    assert f.release(1.0, True) == ["frame 200"]  # back at 1.0
    f.add(1.01, "f1 up", key="f1", alive=True)
    f.add(1.01, "f2 up", key="f2", alive=True)
    f.add(1.2, "frame 201")
    assert f.release(1.5, True) == ["frame 201"]
    assert f.release(1.0 + RETURN_S, True) == [] and f.dropped == 4


def test_a_token_that_does_not_come_back_with_the_router_went_while_it_was_away():
    f: RouterFlaps[str] = RouterFlaps()
    f.add(0.0, "f1 gone", key="f1", alive=False)
    f.add(0.0, "f2 gone", key="f2", alive=False)
    f.release(0.1, False)
    f.release(1.0, True)  # back
    f.add(1.01, "f1 up", key="f1", alive=True)
    assert f.release(1.0 + RETURN_S - 0.01, True) == []
    assert f.release(1.0 + RETURN_S, True) == ["f2 gone"]


def test_a_loss_past_the_grace_is_a_loss_whatever_the_router_does_later():
    f: RouterFlaps[str] = RouterFlaps()
    f.add(0.0, "f3 gone", key="f3", alive=False)
    assert f.release(G, True) == ["f3 gone"]
    assert f.release(G + 0.1, False) == []
    assert f.dropped == 0


def test_flush_lets_everything_through_but_the_returns():
    f: RouterFlaps[str] = RouterFlaps()
    f.add(0.0, "f1 gone", key="f1", alive=False)
    f.release(0.0, False)
    f.add(0.5, "f1 up", key="f1", alive=True)
    f.add(0.5, "frame")
    assert f.flush(0.5, True) == ["frame"]
    g: RouterFlaps[str] = RouterFlaps()
    g.add(0.0, "f1 gone", key="f1", alive=False)
    assert g.flush(0.0, True) == ["f1 gone"]


@given(st.lists(st.tuples(st.floats(0, 0.2), st.sampled_from(["a", "b", None]),
                          st.booleans()), max_size=30))
def test_with_the_router_up_throughout_nothing_is_dropped_or_reordered(changes):
    f: RouterFlaps[int] = RouterFlaps()
    now, out = 0.0, []
    for n, (dt, key, alive) in enumerate(changes):
        now += dt
        f.add(now, n, key, alive)
        out += f.release(now, True)
    out += f.flush(now, True)
    assert out == list(range(len(changes))) and f.dropped == 0
