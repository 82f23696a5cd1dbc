"""The recorder rolls its recording over into parts (rerun's stream holds memory in proportion to what
it wrote); each part verifies and can be viewed alone; a restarted recorder repairs the parts of the
one that died and never overwrites one."""

from __future__ import annotations

import numpy as np

from swarm.core.scenario import circle_swap
from swarm.protocol import wire
from swarm.recording.reader import entity_paths, read_component, verify
from swarm.recording.writer import Recording
from swarm.services.recorder import RecorderNode
from swarm.shell.runtime import RunDir


def _states(tick: int, n: int = 2) -> wire.DroneStates:
    return wire.DroneStates.unpack(wire.DroneStates.pack_fields(
        tick=tick, sim_time_s=tick / 48, ids=np.arange(n), position_m=np.c_[np.arange(n), np.zeros(n), np.ones(n)],
        quaternion_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), euler_rad=np.zeros((n, 3)),
        velocity_mps=np.zeros((n, 3)), body_rates_radps=np.zeros((n, 3)), mode=np.zeros(n, dtype=np.int32)))


def test_the_recording_rolls_over_into_parts_that_each_verify_and_stand_alone(tmp_path):
    run_dir = RunDir(tmp_path / "run")
    run_dir.path.mkdir()

    def open_part() -> Recording:
        return Recording(run_dir.recording_part(run_dir.next_recording_part()), recording_id="r1")

    node = RecorderNode(open_part(), circle_swap(2), next_part=open_part, part_ticks=40)
    for tick in range(100):
        node.handle(_states(tick))
    node.recording.close()
    parts = run_dir.recording_parts()
    assert [p.name for p in parts] == ["recording.rrd", "recording-1.rrd", "recording-2.rrd"] and node.parts == 3
    seen = []
    for part in parts:
        ok, text = verify(part)
        assert ok, text
        assert {"world/bounds", "world/goals", "world/drones/0"} <= entity_paths(part)  # each part views alone
        seen += [t for t, _ in read_component(part, "world/drones/1", "Transform3D:translation") if t is not None]
    assert sorted(seen) == list(range(100))  # every tick in exactly one part


def test_a_new_part_never_overwrites_one_on_disk(tmp_path):
    run_dir = RunDir(tmp_path / "run")
    run_dir.path.mkdir()
    run_dir.recording_part(0).write_bytes(b"x")
    run_dir.recording_part(2).write_bytes(b"x")
    assert run_dir.next_recording_part() == 1
    assert run_dir.next_recording_part(2) == 3
