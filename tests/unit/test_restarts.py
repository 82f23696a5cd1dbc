"""swarm.services.restarts and the recording parts it leads to: restart with the same arguments (the recorder
with the next --part), give up after MAX_RESTARTS, stop when not allowed; repair of a recording whose
writer died. The children are fakes that have exited (all the Restarter reads of a Popen: pid, wait());
tests/system/test_faults.py restarts real ones. No processes, no sockets."""

from __future__ import annotations

import itertools
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from swarm.recording import reader as recording_read
from swarm.recording.writer import Recording
from swarm.services.restarts import Restarter
from swarm.shell.runtime import RunDir
from tests.helpers import wait_until


class _ExitsAtOnce:
    """A child process that has exited with status 3, as far as the Restarter looks at its Popen."""

    _pids = itertools.count(1000)

    def __init__(self, args: list[str]):
        self.args, self.pid = args, next(self._pids)

    def wait(self, timeout: float | None = None) -> int:
        return 3


def _keeper(allowed=lambda: True, max_restarts: int = 2):
    done = threading.Event()
    restarts, commands, asked = [], [], []

    def spawn(child, extra):
        commands.append(child.cmd + extra)
        return _ExitsAtOnce(child.cmd + extra)

    def on_restart(restart):
        restarts.append(restart)
        if len(restarts) == max_restarts:
            done.set()

    def ask() -> bool:  # asked of every exit it notices, under its lock: once that is free, the exit is dealt with
        asked.append(True)
        return allowed()

    keeper = Restarter(ask, spawn, on_restart, describe_exit=lambda code: f"status {code}", lock=threading.Lock(),
                       max_restarts=max_restarts)
    return keeper, restarts, commands, done, asked


def test_a_recorder_is_restarted_with_its_arguments_and_the_next_part_until_the_limit():
    keeper, restarts, commands, done, asked = _keeper(max_restarts=2)
    child = SimpleNamespace(name="recorder", popen=_ExitsAtOnce([]), cmd=["--run-dir", "r"])
    keeper.watch(child)
    assert done.wait(30)
    wait_until(lambda: len(asked) == 3, 30, "the second restart's exit")
    with keeper.lock:
        assert commands == [["--run-dir", "r", "--part", "1"], ["--run-dir", "r", "--part", "2"]]
    assert [r.count for r in restarts] == [1, 2] and all(r.exit == "status 3" for r in restarts)
    assert keeper.counts == {"recorder": 2}  # and no third time


def test_nothing_is_restarted_once_the_run_stops():
    keeper, restarts, commands, _, asked = _keeper(allowed=lambda: False)
    child = SimpleNamespace(name="planner", popen=_ExitsAtOnce([]), cmd=["x"])
    keeper.watch(child)
    wait_until(lambda: asked, 30, "the exit to be noticed")
    with keeper.lock:  # its decision is made: a restart would have spawned by now
        assert commands == [] and keeper.counts == {}
    assert restarts == [] and len(asked) == 1


def test_recording_parts_come_in_order(tmp_path):
    rd = RunDir(tmp_path)
    for name in ("recording-10.rrd", "recording.rrd", "recording-2.rrd", "recording-x.rrd"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in rd.recording_parts()] == ["recording.rrd", "recording-2.rrd", "recording-10.rrd"]
    assert rd.recording_part(0) == rd.recording and rd.recording_part(3).name == "recording-3.rrd"


@pytest.mark.slow  # `rerun rrd verify` and `rerun rrd merge` run as subprocesses
def test_a_recording_cut_off_mid_write_is_repaired(tmp_path: Path):
    path = tmp_path / "recording.rrd"
    with Recording(path, recording_id="run", batch_ticks=1) as rec:
        for tick in range(40):
            rec.log_states(tick, tick * 0.02, [0, 1], np.array([[0.0, 0, 1], [1.0, 0, 1]]) * (1 + tick / 40),
                           np.tile([0.0, 0, 0, 1], (2, 1)))
    whole = path.read_bytes()
    path.write_bytes(whole[: int(len(whole) * 0.7)])  # no footer, a torn chunk: as a SIGKILL leaves it
    assert not recording_read.verify(path)[0]
    repaired, text = recording_read.repair(path)
    assert repaired, text
    assert recording_read.verify(path)[0]
    assert "world/drones" in recording_read.entity_paths(path)


def test_the_health_watch_kills_a_child_that_stopped_answering_and_judges_a_new_one_only_once_it_answered():
    from swarm.services.restarts import HUNG_AFTER_S, HealthWatch

    now = [0.0]
    answers = {"planner": True, "recorder": True}
    popens = {name: SimpleNamespace(pid=pid, poll=lambda: None) for name, pid in (("planner", 10), ("recorder", 20))}
    children = [SimpleNamespace(name=name, popen=popens[name], hung=None) for name in ("planner", "recorder")]
    killed = []
    watch = HealthWatch(children, ask=lambda name: answers[name], kill=lambda child: killed.append(child.name),
                        stopped=threading.Event(), clock=lambda: now[0])
    assert watch.check() == []
    answers["planner"] = False
    now[0] = HUNG_AFTER_S - 0.5
    assert watch.check() == []  # silent, but not for long yet
    now[0] = HUNG_AFTER_S + 0.1
    assert watch.check() == ["planner"] and killed == ["planner"]
    assert children[0].hung == f"no health answer for {HUNG_AFTER_S + 0.1:.1f} s"
    # restarted as a new pid: not judged until it has answered once
    children[0].popen = SimpleNamespace(pid=11, poll=lambda: None)
    now[0] += 10 * HUNG_AFTER_S
    assert watch.check() == []
    answers["planner"] = True
    assert watch.check() == []
    answers["planner"] = False
    now[0] += HUNG_AFTER_S
    assert watch.check() == ["planner"]
