"""What a run leaves in its folder, by the names it had when one module held it all:
re-exported for the code outside the monitor that still imports them from here. The
contract itself is in feswarm.kernel.summary (``summary.json``, ``monitor.json``),
feswarm.kernel.measures (the measures), feswarm.kernel.columns (``timeseries.csv``),
feswarm.kernel.run_dirs (the run folders) and feswarm.kernel.counters (the counters)."""

from __future__ import annotations

from feswarm.kernel.columns import (
    AXES,
    TICK,
    TIME,
    Column,
    ColumnSpec,
    coverage_columns,
    error_column,
    formation_columns,
    gap_column,
    opt_column,
    pos_column,
    truth_column,
)
from feswarm.kernel.counters import (
    AgentCounters,
    Count,
    Counters,
    HostCounters,
    VehicleLink,
)
from feswarm.kernel.measures import (
    AgentMeasure,
    CoverageMeasure,
    Density,
    FollowerMeasure,
    FormationMeasure,
)
from feswarm.kernel.run_dirs import LATEST, new_run_dir
from feswarm.kernel.summary import (
    SCHEMA_VERSION,
    FaultEvent,
    FinalPosition,
    MonitorReport,
    ProcessStatus,
    Region,
    Report,
    SafetyEvent,
    SchemaError,
    Summary,
    process_status,
    read_summary,
    write_monitor_report,
    write_summary,
)

__all__ = [
    "AXES", "LATEST", "SCHEMA_VERSION", "TICK", "TIME", "AgentCounters", "AgentMeasure",
    "Column", "ColumnSpec", "Count", "Counters", "CoverageMeasure", "Density", "FaultEvent",
    "FinalPosition", "FollowerMeasure", "FormationMeasure", "HostCounters", "MonitorReport",
    "ProcessStatus", "Region", "Report", "SafetyEvent", "SchemaError", "Summary",
    "VehicleLink", "coverage_columns", "error_column", "formation_columns", "gap_column",
    "new_run_dir", "opt_column", "pos_column", "process_status", "read_summary",
    "truth_column", "write_monitor_report", "write_summary",
]

