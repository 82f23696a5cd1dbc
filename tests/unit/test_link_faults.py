"""world.link_faults and swarm.services.fault_injection without processes: loss fractions, delays,
determinism, the delay line; the supervisor's signal schedule."""

from __future__ import annotations

import threading
import time

from swarm.core.scenario import FaultSpec
from swarm.services.fault_injection import SignalFault, signal_schedule
from world.link_faults import DelayLine, LinkFaults

DT_S = 1 / 48


def test_a_tenth_of_the_messages_are_lost_and_the_rest_arrive_late():
    faults = LinkFaults((FaultSpec(0.0, "drop", None, "states", 0.1, 20.0),), DT_S)
    fates = [faults.answer_delays_ms(drone_id, tick) for drone_id in range(4) for tick in range(1000)]
    lost = sum(rpm is None for rpm, _ in fates)
    assert 300 < lost < 500  # 10 % of 4000
    assert all(fate == (20.0, 20.0) for fate in fates if fate[0] is not None)  # rpm and trajectory alike
    assert faults.counts["states"] == {"messages": 4000, "dropped": lost, "delayed": 4000 - lost}
    again = LinkFaults(faults.faults, DT_S)
    assert [again.answer_delays_ms(d, t) for d in range(4) for t in range(1000)] == fates  # seeded: repeatable


def test_a_fault_only_touches_its_drone_its_link_and_its_time():
    faults = LinkFaults((FaultSpec(1.0, "delay", 2, "plans", delay_ms=50.0, duration_s=1.0),), DT_S)
    assert faults.any_for(2) and not faults.any_for(1)
    assert faults.answer_delays_ms(2, 47) == (0.0, 0.0)  # before 1 s
    assert faults.answer_delays_ms(2, 48) == (0.0, 50.0)  # the trajectory only
    assert faults.answer_delays_ms(1, 48) == (0.0, 0.0)
    assert faults.answer_delays_ms(2, 96) == (0.0, 0.0)  # over after 1 s
    assert faults.counts["plans"]["delayed"] == 1 and faults.counts["commands"]["messages"] == 0


def test_the_delay_line_runs_callbacks_in_due_order_after_their_delay():
    line = DelayLine()
    done = threading.Event()
    calls = []

    def call(name):
        calls.append((name, time.monotonic()))
        if len(calls) == 3:
            done.set()

    start = time.monotonic()
    line.after(0.06, call, "late")
    line.after(0.02, call, "early")
    line.after(0.0, call, "now")
    assert done.wait(5)
    line.close()
    assert [name for name, _ in calls] == ["now", "early", "late"]
    assert calls[1][1] - start >= 0.02 and calls[2][1] - start >= 0.06


def test_a_stop_with_a_duration_brings_its_own_resume_and_the_schedule_is_in_time_order():
    schedule = signal_schedule((FaultSpec(2.0, "kill", 1), FaultSpec(0.5, "stop", 0, duration_s=1.0),
                                FaultSpec(0.0, "drop", None, "states", 0.1)))
    assert schedule == [SignalFault(0.5, "stop", 0), SignalFault(1.5, "resume", 0), SignalFault(2.0, "kill", 1)]
