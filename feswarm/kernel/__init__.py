"""The kernel every process shares: wire protocol, Zenoh session, scenario, clock, safety
layer, spatial tiles. It depends on nothing else of feswarm."""
