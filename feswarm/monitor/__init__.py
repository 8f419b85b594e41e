"""The monitor: records a run, evaluates the thesis' measure (Sec. 5.2), writes results."""
