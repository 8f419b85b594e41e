"""The results table says how the run went, not only its measure (feswarm.monitor.table):
where an interrupted run stopped, realtime ticks started late, vehicles that stopped flying
before the end and why, the scripted faults, and the rejections by kind."""

from __future__ import annotations

from pathlib import Path

import msgspec

from feswarm.kernel.results import Summary
from feswarm.monitor.table import format_table


def a_summary(**kw: object) -> Summary:
    base: dict[str, object] = {
        "scenario": "formation", "kind": "formation", "controller": "lqr",
        "clock": "realtime", "duration_s": 25.0, "t_max_s": 10.0, "evaluated": True,
        "interrupted": False, "samples": 5001, "recorded_s": 25.0, "rejected_messages": 0,
        "region": {"lo": [-2, -2, 0], "hi": [2, 2, 2]}, "final_positions": [],
        "mpc_fallbacks": 0, "safety_events": [], "reports": [], "noise_std_m": 0.0,
        "inner_loop": "rate", "processes": {"plant/plant": {"role": "plant",
                                                            "state": "done", "rejected": 0,
                                                            "host": {"overruns": 0}}},
        "formation": {"followers": ["f1"], "final_error_m": 0.0004,
                      "max_error_after_settle_m": 0.002, "settle_time_s": 3.1,
                      "per_follower": {"f1": {
                          "final_error_m": 0.0004, "settle_time_s": 3.1,
                          "peak_error_while_masters_move_m": 0.3,
                          "peak_tracking_error_m": 0.2}}}}
    return msgspec.convert({**base, **kw}, Summary)


def test_a_clean_run_says_nothing_beyond_its_measure():
    table = format_table(a_summary(), Path("out"), 30.0)
    assert "25.0 s simulated in 30.0 s wall" in table
    assert "realtime:" not in table and "rejected by kind" not in table
    assert "INTERRUPTED" not in table


def test_an_interrupted_run_says_where_it_stopped():
    table = format_table(a_summary(interrupted=True, recorded_s=12.5), Path("out"), 14.0)
    assert table.startswith("INTERRUPTED: the run did not reach its end (stopped at "
                            "t = 12.50 s)")
    assert "· 12.5 of 25.0 s simulated in 14.0 s wall" in table


def test_a_realtime_run_that_fell_behind_says_so_and_a_punctual_one_does_not():
    late = {"plant/plant": {"role": "plant", "state": "done", "rejected": 0,
                            "host": {"overruns": 2100}}}
    table = format_table(a_summary(processes=late), Path("out"), 35.5)
    assert ("realtime: plant/plant started 2100 ticks late (42.0 % of 5001 recorded): the "
            "machine did not keep up") in table
    few = {"plant/plant": {"role": "plant", "state": "done", "rejected": 0,
                           "host": {"overruns": 3}}}
    line = next(x for x in format_table(a_summary(processes=few), Path("o"), 1.0)
                .splitlines() if x.startswith("realtime:"))
    assert line == "realtime: plant/plant started 3 ticks late (0.1 % of 5001 recorded)"
    lockstep = format_table(a_summary(clock="lockstep", processes=late), Path("o"), 1.0)
    assert "realtime:" not in lockstep  # a lockstep tick cannot be late


def test_vehicles_that_stopped_early_faults_and_rejections_are_named():
    events = [{"t_s": 2.01, "uav": "f2", "mode": "land", "reason": "agent gone",
               "by": "plant", "cause": "lease_land"},
              {"t_s": 4.0, "uav": "f2", "mode": "landed", "reason": "touchdown",
               "by": "plant", "cause": "touchdown"},
              {"t_s": 25.0, "uav": "f1", "mode": "land", "reason": "end of run",
               "by": "plant", "cause": "end_of_run"}]
    faults = [{"index": 0, "kind": "kill", "spec": "kill:f2@2", "target": "f2", "at_s": 2.0,
               "token_lost_at_s": 2.01}]
    procs = {"plant/plant": {"role": "plant", "state": "done", "rejected": 1810,
                             "host": {"overruns": 0},
                             "rejects": {"Setpoint: stale": 1800, "Pose: tick ahead": 7,
                                         "a": 1, "b": 1, "c": 1}}}
    table = format_table(a_summary(safety_events=events, faults=faults, processes=procs,
                                   rejected_messages=1810), Path("out"), 30.0)
    assert "f2: landing at t = 2.01 s (agent gone)" in table
    assert "f1:" not in table.split("follower")[-1].split("all followers")[-1]
    assert "fault 0: kill:f2@2 at t = 2.00 s, f2 seen gone at t = 2.01 s" in table
    assert ("rejected by kind: Setpoint: stale 1800, Pose: tick ahead 7, a 1, b 1, and 1 "
            "more kinds") in table
