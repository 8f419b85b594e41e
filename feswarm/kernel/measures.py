"""The thesis' measures of a run as ``summary.json`` holds them: the formation's (Sec. 5.2,
computed by feswarm.monitor.evaluation) and the coverage's (Sec. 5.4,
feswarm.monitor.coverage_eval). Evolution as the summary's (feswarm.kernel.summary)."""

from __future__ import annotations

import msgspec


class FollowerMeasure(msgspec.Struct):
    final_error_m: float
    settle_time_s: float | None
    peak_error_while_masters_move_m: float | None
    peak_tracking_error_m: float | None  # second half of the masters' motion


class FormationMeasure(msgspec.Struct, kw_only=True):
    """The formation's measure (Sec. 5.2), worst follower; see monitor.evaluation."""

    followers: list[str]
    final_error_m: float
    max_error_after_settle_m: float | None
    settle_time_s: float | None  # after t_max; None: not within 1 cm at the end
    per_follower: dict[str, FollowerMeasure]


class Density(msgspec.Struct):
    weights: list[float]
    means: list[list[float]]
    covs: list[list[list[float]]]
    uniform: float


class AgentMeasure(msgspec.Struct):
    """None where the agent was lost before the end (``lost_at_s``)."""

    final_error_m: float | None
    settle_time_s: float | None
    final_centroid_gap_m: float | None
    lost_at_s: float | None


class CoverageMeasure(msgspec.Struct, kw_only=True):
    """The coverage measure (Sec. 5.4) over the agents alive at the end; see
    monitor.coverage_eval. Also the neighbour traffic each agent received."""

    dims: int
    final_error_m: float
    max_error_after_settle_m: float | None
    settle_time_s: float | None
    final_cost: float  # H(y) (4.7) at the last evaluated sample
    centroid_gap_m: float
    agents_alive_at_end: list[str]
    final_density: Density
    per_agent: dict[str, AgentMeasure]
    inbound_pose_msgs_per_agent_per_s: float | None
    inbound_pose_msgs_per_s_by_agent: dict[str, float]
    all_to_all_pose_msgs_per_agent_per_s: float
