"""What the pipeline counted, and the summary of a run the report prints."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from companion import mavlink

if TYPE_CHECKING:
    from companion.pipeline.core import Pipeline


@dataclass(slots=True)
class Counters:
    """What the pipeline skipped, and why."""

    other_system_imu: int = 0  # IMU messages from a system that is not the vehicle
    other_imu_stream: int = 0  # vehicle IMU messages of a stream not selected
    imu_not_updated: int = 0  # HIGHRES_IMU whose fields_updated has no accel bits
    imu_rejected: int = 0  # IMU samples the estimator refused (non-finite values)
    other_baro_stream: int = 0
    baro_repeats: int = 0  # identical pressure and temperature repeated
    baro_rejected: int = 0  # samples the estimator did not use (gate, invalid, ...)
    other_attitude_stream: int = 0
    reference_repeats: int = 0
    reference_ignored: int = 0  # other reference systems, or the reference disabled
    reference_before_clock: int = 0  # arrived before the clock map existed
    reference_rejected: int = 0
    reference_revoked: int = 0  # a reference system that turned out to be a vehicle
    reference_bad_time: int = 0  # arrived at a receive time far from the vehicle's
    time_dropped: int = 0  # barometer/attitude samples that did not fit the vehicle clock
    gnss_no_fix: int = 0  # GPS_RAW_INT without a 3-D fix
    gnss_rejected: int = 0  # GNSS altitudes the estimator did not use
    imu_switches: int = 0
    baro_switches: int = 0
    attitude_switches: int = 0
    epochs: int = 0  # reboots / time jumps
    undecodable: int = 0  # messages whose fields could not be read
    header_only: int = 0  # the first message of a stream switched to, read header-only
    imu_gaps: int = 0  # consecutive used IMU samples more than gap_s apart
    max_imu_gap_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def summarize(pipe: Pipeline) -> dict[str, Any]:
    """Everything the report prints of a pipeline (plain data, JSON-friendly): the
    selection, the streams with their rates, the counters, the clock, the estimator's own
    statistics."""
    est = pipe.est
    sel = pipe.sel
    streams = []
    starts = [s.first_recv for s in pipe.streams.values() if s.first_recv == s.first_recv]
    for key, s in sorted(pipe.streams.items(), key=lambda kv: (-kv[1].count, kv[0])):
        streams.append({"type": key[0], "sysid": key[1], "compid": key[2],
                        "count": s.count, "used": s.used, "rate_hz": s.rate_hz(),
                        "gaps": s.gaps, "gap_s": s.gap_s,
                        "largest_gaps": sorted(s.largest_gaps, key=lambda g: -g[1])})
    recv_span = (pipe.last_recv - pipe.first_recv) if (
        pipe.first_recv is not None and pipe.last_recv is not None) else 0.0
    counters = pipe.counters.as_dict()
    clock = pipe.clock
    # IMU samples the timeline held or dropped, and those not later than the last
    counters["time_dropped"] += clock.stats.held
    counters["imu_backwards"] = clock.stats.backwards
    return {
        "streams_t0": min(starts) if starts else 0.0,  # the streams' clock at the log's start
        "duration_s": pipe.duration_s,
        "receive_span_s": recv_span,
        "vehicle": sel.vehicle,
        "autopilot": mavlink.autopilot_label(sel.autopilot),
        "imu": sel.imu[0] if sel.imu else None,
        "imu_history": sel.imu_history,
        "baro": sel.baro[0] if sel.baro else None,
        "attitude": sel.attitude[0] if sel.attitude else None,
        "reference": (f"{sel.reference[0]} sys {sel.reference[1]}"
                      if sel.reference else None),
        "reference_enabled": pipe.identity.use_reference,
        "reference_coverage": pipe.reference_coverage,
        "clock_skew": clock.skew,
        "clock": {"samples": clock.map_stats.samples,
                  "outliers": clock.map_stats.outliers,
                  "resets": clock.map_stats.resets,
                  "pauses": clock.timeline.stats.pauses,
                  "realigned": clock.timeline.stats.realigned},
        "streams": streams,
        "counters": counters,
        "timeline_dropped": clock.timeline.stats.dropped,
        "ignored_types": pipe.ignored_types,
        "estimator": est.stats.as_dict(),
        "accel_bias_mps2": est.accel_bias,
        "baro_bias_m": est.baro_bias,
    }
