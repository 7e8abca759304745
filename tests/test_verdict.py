"""The verdict rules on their own (actuation_core.verdict, no ROS): levels, the worst wins, exit codes."""
from __future__ import annotations

import pytest

from actuation_core.verdict import (EXIT_CODES, EXIT_USAGE, REASONS, Reason, Verdict, combine, fault_reason,
                                    level_of_severity)


def test_worst_reason_wins_and_info_leaves_a_run_nominal():
    v = Verdict()
    assert v.verdict == "nominal" and v.exit_code == 0
    v.add("info", "deadline_missed", "fast pacing")
    assert v.verdict == "nominal" and v.exit_code == 0
    v.add("degraded", "stopped_early", "ended at 1 s of 3 s")
    assert v.verdict == "degraded" and v.exit_code == 3
    v.add("invalid", "record_lost", "/ha/state: 5596 missing")
    assert v.verdict == "invalid" and v.exit_code == 4
    v.add("failed", "interrupted", "SIGTERM")
    assert v.verdict == "failed" and v.exit_code == 1
    assert [r.level for r in v.sorted_reasons()] == ["failed", "invalid", "degraded", "info"]


def test_exit_codes_are_distinct_and_keep_2_for_bad_input():
    codes = list(EXIT_CODES.values()) + [EXIT_USAGE]
    assert len(set(codes)) == len(codes)
    assert EXIT_CODES == {"nominal": 0, "failed": 1, "degraded": 3, "invalid": 4} and EXIT_USAGE == 2


def test_fault_severities_map_to_levels_and_an_unknown_one_is_never_silent():
    assert [level_of_severity(s) for s in (0, 1, 2)] == ["info", "degraded", "invalid"]
    assert level_of_severity(7) == "invalid"
    assert fault_reason("ha_plant", "valve_jam", "ha_plant", 2.0, "stuck", None).level == "degraded"


def test_the_same_fault_found_twice_is_listed_once():
    v = Verdict()
    v.extend([fault_reason("surface_plant", "actuator_lost", "ha_plant", 1.5, "silent", 1)] * 2)
    assert len(v.reasons) == 1


def test_fault_events_are_one_reason_per_source_kind_and_target_and_other_runs_are_invalid():
    """A node reports a rejection when it first happens, then its count once a second: one reason each, at the
    worst severity, saying how many; another run's events (a shared domain) are one invalid reason per run."""
    from actuation_core.verdict import fault_reasons

    ev = [dict(source="ha_plant", kind="rejected_message", target="/actuators/command", t=0.1 * i, detail=f"n={i}",
               severity=2, run_id=0xA) for i in range(5)]
    ev += [dict(source="sync_controller", kind="mode_change", target="ha_plant", t=1.0, detail="op", severity=0,
                run_id=0xA),
           dict(source="sync_controller", kind="mode_change", target="ha_plant", t=2.0, detail="lost", severity=1,
                run_id=0xA),
           dict(source="surface_plant", kind="foreign_publisher", target="/clock", t=0.0, detail="x", severity=2,
                run_id=0xB),
           dict(source="ha_plant", kind="foreign_publisher", target="/ha/state", t=0.0, detail="y", severity=2,
                run_id=0xB)]
    rs = fault_reasons(ev, run_id=0xA)
    assert [(r.level, r.source) for r in rs] == [("invalid", "ha_plant"), ("degraded", "sync_controller"),
                                                 ("invalid", "/faults")]
    assert rs[0].detail == "rejected_message (/actuators/command) at t = 0.000 s: n=0 (5 events of this kind, the " \
                           "last at t = 0.400 s)"
    assert "2 /faults event(s) of another run (run id 0xb, this run 0xa)" in rs[2].detail
    assert "surface_plant: foreign_publisher x1" in rs[2].detail
    # run id unknown (a bag without /run/verdict): every event counts as the run's
    assert len(fault_reasons(ev)) == 4


def test_round_trip_and_bad_level():
    v = Verdict()
    v.add("degraded", "node_lost", "ha_plant killed", "runner")
    assert Verdict.from_dict(v.as_dict()).as_dict() == v.as_dict()
    with pytest.raises(ValueError, match="reason level"):
        Reason("bad", "x", "y")


def test_combine_and_every_reason_documented():
    assert combine([]) == "nominal"
    assert combine(["nominal", "invalid", "degraded"]) == "invalid"
    for kind, (level, who, meaning) in REASONS.items():
        assert kind and who and len(meaning) > 20
