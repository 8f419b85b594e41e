"""The arrays the measure is computed on, from the recorded samples: the ticks at which every
vehicle was measured (one host), or each reference tick paired with the other hosts'
samples nearest in time (several hosts, feswarm.host.claims); and which agents were alive
at each sample."""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from feswarm.kernel.scenario import Scenario

log = logging.getLogger("monitor")

#: (tick, uav, t, pos) of one recorded pose.
Sample = tuple[int, str, float, tuple[float, float, float]]
#: (ticks (T,), t (T,), y (T, V, 3)).
Assembled = tuple[NDArray[np.int_], NDArray[np.float64], NDArray[np.float64]]


def assemble(sc: Scenario, samples: list[Sample],
             host_of: Callable[[str], str | None] | None = None
             ) -> Assembled:
    """Ticks at which every vehicle was measured: (ticks (T,), t (T,), y (T, V, 3)).
    ``host_of``: the host that flies each vehicle; with several, ``assemble_across``."""
    if host_of is not None and len({host_of(v) for v in sc.ids}) > 1:
        return assemble_across(sc, samples, host_of)
    return complete_ticks(sc.ids, samples)


def complete_ticks(ids: list[str], samples: list[Sample]
                   ) -> Assembled:
    """The ticks at which every vehicle of ``ids`` was measured, their times and poses."""
    index = {v: k for k, v in enumerate(ids)}
    by_tick: dict[int, dict[str, tuple[float, float, float]]] = {}
    times: dict[int, float] = {}
    for tick, uav, t, pos in samples:
        by_tick.setdefault(tick, {})[uav] = pos
        times[tick] = t
    full = sorted(k for k, row in by_tick.items() if len(row) == len(index))
    if len(full) < len(by_tick):
        log.warning("%d of %d ticks lack some vehicle's pose and are left out",
                    len(by_tick) - len(full), len(by_tick))
    if by_tick:
        log.info("recorded ticks %d..%d", min(by_tick), max(by_tick))
    y = np.empty((len(full), len(index), 3))
    for n, k in enumerate(full):
        for uav, pos in by_tick[k].items():
            y[n, index[uav]] = pos
    return np.array(full, dtype=int), np.array([times[k] for k in full]), y


#: Across hosts, another host's sample pairs with a reference tick within this fraction of
#: the reference's tick period (its median).
PAIRING = 0.5


def assemble_across(sc: Scenario, samples: list[Sample], host_of: Callable[[str], str | None]
                    ) -> Assembled:
    """``assemble`` for vehicles flown by several hosts (feswarm.host.claims): each host
    numbers its own ticks, on the run's one clock. The reference is the host of the first
    vehicle: its complete ticks (all its vehicles), each with every other vehicle's sample
    nearest in time, within PAIRING of the reference's period; a tick some vehicle has no
    such sample for is left out."""
    ref = host_of(sc.ids[0])
    ref_ids = [v for v in sc.ids if host_of(v) == ref]
    ticks, t, y_ref = complete_ticks(ref_ids, [s for s in samples if s[1] in ref_ids])
    index = {v: k for k, v in enumerate(sc.ids)}
    y = np.full((len(t), len(index), 3), np.nan)
    for k, v in enumerate(ref_ids):
        y[:, index[v]] = y_ref[:, k]
    tol = PAIRING * (float(np.median(np.diff(t))) if len(t) > 1 else 0.0)
    ok = np.ones(len(t), dtype=bool)
    by_uav: dict[str, list[tuple[float, tuple[float, float, float]]]] = {}
    for _, uav, t_s, pos in samples:
        if uav not in ref_ids:
            by_uav.setdefault(uav, []).append((t_s, pos))
    for v in sc.ids:
        if v in ref_ids:
            continue
        rows = sorted(by_uav.get(v, []))
        if not rows:
            ok[:] = False
            continue
        ts = np.array([r[0] for r in rows])
        ps = np.array([r[1] for r in rows])
        hi = np.clip(np.searchsorted(ts, t), 0, len(ts) - 1)
        lo = np.clip(hi - 1, 0, len(ts) - 1)
        near = np.where(np.abs(ts[lo] - t) <= np.abs(ts[hi] - t), lo, hi)
        ok &= np.abs(ts[near] - t) <= tol
        y[:, index[v]] = ps[near]
    if not ok.all():
        log.warning("%d of %d ticks of %s lack another host's sample within %.1f ms and are "
                    "left out", int((~ok).sum()), len(t), ref, tol * 1e3)
    return ticks[ok], t[ok], y[ok]


def agents_alive(sc: Scenario, t: NDArray[np.float64], events: list[tuple[float, str, bool]]
                 ) -> NDArray[np.bool_]:
    """(T, N) whether vehicle n's agent was alive at sample t[k], from the liveliness
    events in arrival order (alive until its first loss; the last event at a time wins)."""
    index = {v: n for n, v in enumerate(sc.ids)}
    alive = np.ones((len(t), len(index)), dtype=bool)
    for t_e, uav, up in events:  # later events overwrite earlier ones from their time on
        if uav in index:
            alive[t >= t_e, index[uav]] = up
    return alive
