"""swarm.services.verdict: success, the summary's reason, the exit status and the faults' detection
latencies, from what the world reported, the goal figures and what the supervisor observed. Pure: no
processes, no files."""

from __future__ import annotations

import json

import pytest

from swarm.core.choices import ExitCode, StopReason
from swarm.core.records import FaultRecord
from swarm.services.verdict import (
    GoalFigures,
    KillRecord,
    Observation,
    WorldReport,
    detected_after_s,
    judge,
    parse_stop_reason,
)

ALL_REACHED = GoalFigures({"0": True, "1": True, "2": True})
CONTACT = {"t": 1.5, "kind": "drone-drone", "a": 0, "b": 1}


def _world(stop=StopReason.SHUTDOWN, contacts=(), faults=()) -> WorldReport:
    return WorldReport(stop_reason=stop, contacts=tuple(contacts), faults=tuple(faults))


def test_every_drone_at_its_goal_without_contact_succeeds_with_the_stop_reason():
    v = judge(_world(StopReason.ALL_AT_GOAL), ALL_REACHED, Observation(stop_reason=StopReason.ALL_AT_GOAL))
    assert v.success is True
    assert v.reason == "every drone reached its goal" and type(v.reason) is str
    assert v.exit_code is ExitCode.OK and v.failure_reason == ""


def test_collisions_fail_the_run_and_are_counted():
    v = judge(_world(contacts=[CONTACT, {**CONTACT, "t": 2.0}]), ALL_REACHED,
              Observation(stop_reason=StopReason.ALL_AT_GOAL))
    assert v.success is False and v.reason == "2 collision(s)" and v.exit_code is ExitCode.FAILURE


def test_a_collision_counts_even_in_an_open_ended_run_stopped_by_ctrl_c():
    v = judge(_world(contacts=[CONTACT]), GoalFigures({"0": False}),
              Observation(stop_reason=StopReason.INTERRUPTED, open_ended=True, interrupted=True))
    assert v.reason == "1 collision(s)" and v.exit_code is ExitCode.FAILURE


def test_a_missed_goal_names_the_drones_that_missed_it():
    goals = GoalFigures({"0": True, "1": False, "2": True, "3": False})
    v = judge(_world(StopReason.DURATION), goals, Observation(stop_reason=StopReason.DURATION))
    assert v.success is False
    assert v.reason == "drone(s) 1, 3 did not reach their goal" and v.exit_code is ExitCode.FAILURE


def test_no_drone_at_all_is_no_success():
    v = judge(_world(), GoalFigures({}), Observation(stop_reason=StopReason.DURATION))
    assert v.success is False and v.exit_code is ExitCode.FAILURE and v.reason == "duration reached"


@pytest.mark.parametrize("stop", [StopReason.INTERRUPTED, StopReason.SWARM_DOWN])
def test_an_open_ended_run_stopped_by_ctrl_c_or_swarm_down_exits_0_though_nobody_reached_a_goal(stop):
    goals = GoalFigures({"0": False, "1": True})
    v = judge(_world(stop), goals, Observation(stop_reason=stop, open_ended=True, interrupted=True))
    assert v.success is False  # nobody asked for the goals: not reaching them is no failure either
    assert v.reason == str(stop) and v.failure_reason == ""
    assert v.exit_code is ExitCode.OK


@pytest.mark.parametrize("stop", [StopReason.INTERRUPTED, StopReason.SWARM_DOWN])
def test_an_open_ended_run_that_reached_its_goals_when_stopped_succeeds(stop):
    v = judge(_world(stop), ALL_REACHED, Observation(stop_reason=stop, open_ended=True, interrupted=True))
    assert v.success is True and v.reason == str(stop) and v.exit_code is ExitCode.OK


@pytest.mark.parametrize("stop", [StopReason.INTERRUPTED, StopReason.SWARM_DOWN])
def test_a_planned_run_cut_short_by_ctrl_c_or_swarm_down_fails_with_that_reason(stop):
    v = judge(_world(stop), ALL_REACHED, Observation(stop_reason=stop, open_ended=False, interrupted=True))
    assert v.success is False and v.reason == str(stop) and v.exit_code is ExitCode.FAILURE


def test_an_open_ended_run_stopped_otherwise_still_wants_its_goals():
    v = judge(_world(StopReason.WORLD_STOPPED), GoalFigures({"0": False}),
              Observation(stop_reason=StopReason.WORLD_STOPPED, open_ended=True))
    assert v.reason == "drone(s) 0 did not reach their goal" and v.exit_code is ExitCode.FAILURE


def test_a_world_that_stopped_at_its_duration_is_no_failure_when_its_token_vanished_first():
    seen = Observation(stop_reason=StopReason.WORLD_LOST, world_lost=True,
                       world_lost_fault={"t": 10.0, "id": -1, "kind": "world_lost", "detected_wall_unix_s": 100.0})
    v = judge(_world(StopReason.DURATION), ALL_REACHED, seen)
    assert v.success is True and v.reason == "duration reached" and v.exit_code is ExitCode.OK
    assert v.stop_reason is StopReason.DURATION
    assert v.faults == []  # the world wrote its statistics: no world_lost fault


@pytest.mark.parametrize("stop", [StopReason.ALL_AT_GOAL, StopReason.SHUTDOWN, StopReason.INTERRUPTED,
                                  StopReason.SWARM_DOWN])
def test_a_world_that_stopped_in_order_is_no_failure_when_its_token_vanished(stop):
    v = judge(_world(stop), ALL_REACHED, Observation(stop_reason=StopReason.WORLD_LOST, world_lost=True))
    assert v.success is True and v.reason == str(stop)


def test_a_world_lost_mid_run_fails_and_its_fault_is_kept():
    fault = {"t": 3.2, "id": -1, "kind": "world_lost", "source": "supervisor", "detected_wall_unix_s": 100.0}
    seen = Observation(stop_reason=StopReason.WORLD_LOST, world_lost=True, world_lost_fault=FaultRecord.from_json(fault))
    v = judge(None, ALL_REACHED, seen)
    assert v.success is False and v.reason == "the world left no statistics" and v.exit_code is ExitCode.FAILURE
    assert v.faults == [{**fault, "detected_after_s": None}]


@pytest.mark.parametrize("world_stop", [None, StopReason.WORLD_EXITED, StopReason.WORLD_STOPPED])
def test_a_world_lost_whose_statistics_say_no_orderly_stop_fails(world_stop):
    v = judge(_world(world_stop), ALL_REACHED, Observation(stop_reason=StopReason.WORLD_LOST, world_lost=True))
    assert v.success is False and v.reason == "the world process was lost" and v.exit_code is ExitCode.FAILURE


def test_a_world_that_died_keeps_the_supervisor_s_own_reason():
    seen = Observation(stop_reason=StopReason.WORLD_EXITED, world_lost=True,
                       failure_reason="the world process died (killed by SIGKILL); see logs/world.log")
    v = judge(None, ALL_REACHED, seen)
    assert v.reason.startswith("the world process died") and v.exit_code is ExitCode.FAILURE


def test_a_world_that_stopped_itself_at_its_duration_says_duration_reached():
    v = judge(_world(StopReason.DURATION), ALL_REACHED, Observation(stop_reason=StopReason.WORLD_STOPPED))
    assert v.success is True and v.reason == "duration reached"


def test_a_ctrl_c_after_the_world_stopped_at_its_duration_fails_a_planned_run_with_duration_reached():
    seen = Observation(stop_reason=StopReason.WORLD_STOPPED, interrupted=True)
    v = judge(_world(StopReason.DURATION), ALL_REACHED, seen)
    assert v.success is False and v.reason == "duration reached" and v.exit_code is ExitCode.FAILURE


def test_a_world_that_stopped_itself_otherwise_says_the_world_stopped():
    v = judge(_world(None), ALL_REACHED, Observation(stop_reason=StopReason.WORLD_STOPPED))
    assert v.success is True and v.reason == "the world stopped"


def test_an_agent_that_could_not_start_fails_the_run():
    seen = Observation(stop_reason=StopReason.AGENT_START_FAILED,
                       failure_reason="agent-2 could not start (status 2); see logs/agent-2.log")
    v = judge(_world(StopReason.AGENT_START_FAILED), ALL_REACHED, seen)
    assert v.success is False and v.reason == seen.failure_reason and v.exit_code is ExitCode.FAILURE


def test_a_failure_the_supervisor_noticed_fails_even_an_open_ended_run():
    seen = Observation(stop_reason=StopReason.STARTUP_FAILED, failure_reason="planner did not come up within 30 s",
                       open_ended=True)
    v = judge(_world(), ALL_REACHED, seen)
    assert v.success is False and v.reason == "planner did not come up within 30 s"
    assert v.exit_code is ExitCode.FAILURE


def test_a_world_without_statistics_fails():
    v = judge(None, ALL_REACHED, Observation(stop_reason=StopReason.ALL_AT_GOAL))
    assert v.success is False and v.reason == "the world left no statistics"


def test_world_report_parses_world_stats_and_tolerates_unknown_stop_reasons():
    stats = {"stop_reason": "duration reached", "contacts": [CONTACT], "faults": [{"id": 1}], "ticks": 10}
    report = WorldReport.from_stats(stats)
    assert report.stop_reason is StopReason.DURATION and report.contacts == (CONTACT,)
    assert report.faults == ({"id": 1},)
    assert WorldReport.from_stats({"stop_reason": ""}).stop_reason is None
    assert parse_stop_reason("something else") is None and parse_stop_reason(None) is None
    assert parse_stop_reason("start-up failed") is StopReason.STARTUP_FAILED


# ---- fault latencies -------------------------------------------------------------------------------


def _lost(drone_id: int, detected: float) -> FaultRecord:
    return FaultRecord.noticed(2.0, drone_id, "agent_lost", "supervisor", detected)


def test_detected_after_s_is_measured_from_the_latest_kill_of_that_drone_within_10_s():
    kills = [KillRecord(1, 992.0), KillRecord(1, 995.0), KillRecord(2, 999.5), KillRecord(1, 1001.0)]
    # 1001 is after the detection (no start of it), 999.5 is another drone's, 992 is not the latest: 995 counts
    assert detected_after_s(_lost(1, 1000.0).to_json(), kills) == 5.0
    assert detected_after_s(_lost(2, 1000.0).to_json(), kills) == 0.5


def test_detected_after_s_is_none_without_a_kill_within_10_s():
    assert detected_after_s(_lost(1, 1000.0).to_json(), [KillRecord(1, 990.0)]) is None  # exactly 10 s: too old
    assert detected_after_s(_lost(1, 1000.0).to_json(), [KillRecord(3, 999.0)]) is None
    assert detected_after_s(_lost(1, 1000.0).to_json(), []) is None


def test_the_verdict_works_out_the_latency_of_every_detected_fault_of_the_world_and_the_supervisor():
    world_fault = {"t": 1.0, "id": 0, "kind": "agent_silent", "detected_wall_unix_s": 500.25}
    injected = {"t": 1.0, "id": 0, "kind": "kill"}  # not detected: no latency
    seen = Observation(stop_reason=StopReason.ALL_AT_GOAL, faults=(_lost(1, 1000.0),),
                       kills=(KillRecord(0, 500.0), KillRecord(1, 999.9)))
    v = judge(_world(faults=[world_fault, injected]), ALL_REACHED, seen)
    assert [f.get("detected_after_s", "-") for f in v.faults] == [0.25, "-", 0.1]
    assert [f["kind"] for f in v.faults] == ["agent_silent", "kill", "agent_lost"]
    assert "detected_after_s" not in world_fault  # the inputs are left as they were


def test_kill_records_come_from_kills_jsonl_lines_in_file_order_skipping_bad_ones():
    lines = [json.dumps({"id": 1, "signal": "KILL", "pid": 42, "wall_unix_s": 12.5, "source": "swarm kill"}),
             "not json", json.dumps([1, 2]), json.dumps({"id": 2}),
             json.dumps({"id": 3, "wall_unix_s": 14})]
    assert KillRecord.parse_lines(lines) == [KillRecord(1, 12.5), KillRecord(3, 14.0)]


def test_a_fault_record_is_the_same_json_object_the_world_and_the_supervisor_wrote_before():
    record = FaultRecord.noticed(1.23456789, 3, "agent_silent", "world", 1000.5)
    as_json = record.to_json()
    assert as_json == {"t": 1.2346, "id": 3, "kind": "agent_silent", "source": "world", "detected_wall_unix_s": 1000.5}
    assert FaultRecord.from_json(json.loads(json.dumps(as_json))) == record
    assert FaultRecord.from_json({"t": 1.0, "id": 0, "kind": "kill"}) is None  # an injected fault is no detection
