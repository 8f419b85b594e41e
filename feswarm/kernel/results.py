"""What a run leaves in its folder, by the names it had when one module held it all:
re-exported for the code outside the monitor that still imports them from here. The
contract itself is in feswarm.kernel.summary (``summary.json``, ``monitor.json``),
feswarm.kernel.measures (the measures), feswarm.kernel.columns (``timeseries.csv``),
feswarm.kernel.run_dirs (the run folders) and feswarm.kernel.counters (the counters)."""

from __future__ import annotations

from collections.abc import Mapping

import msgspec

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
    VEHICLE_FIELDS,
    VEHICLE_PREFIX,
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
    "AXES", "LATEST", "SCHEMA_VERSION", "TICK", "TIME", "VEHICLE_FIELDS", "VEHICLE_PREFIX",
    "AgentCounters", "AgentMeasure", "Column", "ColumnSpec", "Count", "Counters",
    "CoverageMeasure", "Density", "FaultEvent", "FinalPosition", "FollowerMeasure",
    "FormationMeasure", "HostCounters", "MonitorReport", "ProcessStatus", "Region", "Report",
    "SafetyEvent", "SchemaError", "Summary", "VehicleLink", "coverage_columns",
    "error_column", "formation_columns", "gap_column", "new_run_dir", "opt_column",
    "pos_column", "process_status", "read_summary", "truth_column", "vehicle_key",
    "vehicle_links", "write_monitor_report", "write_summary",
]


def vehicle_key(uav: str, name: str) -> str:
    """MIGRATION ONLY: the flat counter name of ``uav``'s ``name`` (a key of VEHICLE_FIELDS)."""
    return f"{VEHICLE_PREFIX}{uav}.{name}"


def vehicle_links(counters: Mapping[str, int]) -> dict[str, VehicleLink]:
    """MIGRATION ONLY: the ``vehicle.<id>.<name>`` counters, typed per vehicle."""
    fields: dict[str, dict[str, float]] = {}
    for k, v in counters.items():
        if not k.startswith(VEHICLE_PREFIX):
            continue
        uav, _, name = k[len(VEHICLE_PREFIX):].rpartition(".")
        if uav and name in VEHICLE_FIELDS:
            field, scale = VEHICLE_FIELDS[name]
            fields.setdefault(uav, {})[field] = v / scale if scale != 1 else v
    return {uav: msgspec.convert(f, VehicleLink) for uav, f in sorted(fields.items())}
