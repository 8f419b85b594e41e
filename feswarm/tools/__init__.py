"""The launchers and one-shot tools: run, compare, estop, router, the density driver."""
