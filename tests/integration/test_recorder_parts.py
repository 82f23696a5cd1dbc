"""The recorder rolls its recording over into parts, on one rerun stream (a new stream per part kept
0.8 MB each until the process ended); each part verifies and can be viewed alone; a restarted
recorder repairs the parts of the one that died and never overwrites one."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.choices import EventKind
from swarm.core.scenario import circle_swap
from swarm.protocol import wire
from swarm.recording.reader import entity_paths, read_component, verify
from swarm.recording.writer import Recording
from swarm.services.recorder import PathToDraw, RecorderNode
from swarm.shell.runtime import RunDir


def _states(tick: int, n: int = 2) -> wire.DroneStates:
    return wire.DroneStates.unpack(wire.DroneStates.pack_fields(
        tick=tick, sim_time_s=tick / 48, ids=np.arange(n), position_m=np.c_[np.arange(n), np.zeros(n), np.ones(n)],
        quaternion_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), euler_rad=np.zeros((n, 3)),
        velocity_mps=np.zeros((n, 3)), body_rates_radps=np.zeros((n, 3)), mode=np.zeros(n, dtype=np.int32)))


@pytest.mark.slow  # `rerun rrd verify` runs as a subprocess
def test_the_recording_rolls_over_into_parts_that_each_verify_and_stand_alone(tmp_path):
    run_dir = RunDir(tmp_path / "run")
    run_dir.path.mkdir()

    def next_part(recording: Recording) -> Recording:
        return recording.next_part(run_dir.recording_part(run_dir.next_recording_part()))

    first = Recording(run_dir.recording_part(0), recording_id="r1")
    node = RecorderNode(first, circle_swap(2), next_part=next_part, part_ticks=40)
    for tick in range(100):
        node.handle(_states(tick))
    node.recording.close()
    parts = run_dir.recording_parts()
    assert [p.name for p in parts] == ["recording.rrd", "recording-1.rrd", "recording-2.rrd"] and node.parts == 3
    seen = []
    for part in parts:
        ok, text = verify(part)
        assert ok, text
        assert {"world/bounds", "world/goals", "world/drones"} <= entity_paths(part)  # each part views alone
        rows = read_component(part, "world/drones", "Boxes3D:centers")
        assert all(len(centers) == 2 for _, centers in rows)  # both drones in every row
        seen += [t for t, _ in rows if t is not None]
        labels = read_component(part, "world/drones", "Boxes3D:labels")  # each part names its drones itself
        assert labels and [str(v) for v in labels[0][1]] == ["0", "1"]
    assert sorted(seen) == list(range(100))  # every tick in exactly one part


def test_a_new_part_never_overwrites_one_on_disk(tmp_path):
    run_dir = RunDir(tmp_path / "run")
    run_dir.path.mkdir()
    run_dir.recording_part(0).write_bytes(b"x")
    run_dir.recording_part(2).write_bytes(b"x")
    assert run_dir.next_recording_part() == 1
    assert run_dir.next_recording_part(2) == 3


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 1e6


@pytest.mark.slow  # `rerun rrd verify` runs as a subprocess
def test_rolling_over_many_parts_keeps_the_recorder_s_memory_flat(tmp_path):
    """An hour of a run is 60 parts: each new rerun stream kept ~0.8 MB (66 MB an hour); one stream
    whose file is swapped keeps nothing of the parts it finished."""
    run_dir = RunDir(tmp_path / "run")
    run_dir.path.mkdir()
    node = RecorderNode(Recording(run_dir.recording_part(0), recording_id="r1"), circle_swap(4),
                        next_part=lambda rec: rec.next_part(run_dir.recording_part(run_dir.next_recording_part())),
                        part_ticks=48)
    rss = []
    for tick in range(48 * 60):
        node.handle(_states(tick, n=4))
        if tick % 48 == 47:
            rss.append(_rss_mb())
    node.recording.close()
    assert node.parts == 60
    assert rss[-1] - rss[4] < 8.0, rss
    ok, text = verify(run_dir.recording_part(30))
    assert ok, text


@pytest.mark.slow  # `rerun rrd verify` runs as a subprocess
def test_a_leave_or_a_new_agent_releases_what_the_recorder_kept_of_the_drone(tmp_path):
    rec = Recording(tmp_path / "r.rrd", recording_id="r1")
    node = RecorderNode(rec, circle_swap(2))

    def event(kind: str, tick: int, drone_id: int = 1) -> wire.Event:
        return wire.Event(sim_time_s=tick / 48, tick=tick, kind=kind, drone_id=drone_id, text=kind)

    for tick in range(10):
        node.handle(_states(tick))
    node.handle(PathToDraw(1, np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])))
    assert 1 in node._paths and 1 in rec._trails
    node.handle(event(EventKind.LEAVE, 10))
    assert 1 not in node._paths and 1 not in rec._trails
    assert 0 in rec._trails  # the others keep theirs
    for tick in range(10, 20):
        node.handle(_states(tick, n=1))
    assert 1 not in rec._trails  # nothing comes back for a drone that is not there
    node.handle(event(EventKind.REJOIN, 20))
    for tick in range(20, 23):
        node.handle(_states(tick))
    assert rec._trails[1].count == 3  # a new agent's trail starts at its first pose
    node.handle(event(EventKind.COLLISION, 23))  # other events release nothing
    assert rec._trails[1].count == 3
    rec.close()
    ok, text = verify(tmp_path / "r.rrd")
    assert ok, text
    # the drones drawn follow who is there: both, then drone 0 alone, then both again
    labels = read_component(tmp_path / "r.rrd", "world/drones", "Boxes3D:labels")
    assert [(t, [str(v) for v in ids]) for t, ids in labels] == [(0, ["0", "1"]), (10, ["0"]), (20, ["0", "1"])]
