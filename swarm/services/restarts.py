"""Keeping the planner and the recorder alive: the supervisor restarts them when they die mid-run.

Neither is needed for flight (agents keep their last path when the planner does not answer; nobody
waits for the recorder), so a restart is all it takes. The world is not restarted: its physics state
is the run. A restarted recorder writes the next part of the recording (`recording-<n>.rrd`, same
rerun recording id): a file that lost its writer mid-chunk cannot be appended to.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from swarm.core.choices import Role

log = logging.getLogger(Role.SUPERVISOR)

RESTARTABLE = (Role.PLANNER, Role.RECORDER)
MAX_RESTARTS = 3  # per process and run: beyond that it is a crash loop, and the flight goes on without it


# A restartable process that has answered its health query once and then answers none for this long
# is hung (SIGSTOP, a deadlock): it is killed, and so restarted. Its liveliness token would outlive it
# for zenoh's lease, and a stopped process's TCP link stays open.
HEALTH_PERIOD_S = 1.0
HUNG_AFTER_S = 3.0


class HealthWatch:
    """Asks each restartable child `health/<name>` every HEALTH_PERIOD_S (ask(name) -> answered?) and
    kills one that stopped answering for HUNG_AFTER_S (kill(child)); the Restarter then restarts it and
    reports the hang. A child is judged only once it has answered since it was (re)started."""

    def __init__(self, children, ask: Callable[[str], bool], kill: Callable, stopped: threading.Event,
                 clock: Callable[[], float] = time.monotonic):
        self.children, self.ask, self.kill, self.stopped, self.clock = children, ask, kill, stopped, clock
        self._last_ok: dict[str, tuple[int, float]] = {}  # name -> (pid it answered as, when)

    def check(self) -> list[str]:
        """One round; the names of the children killed in it."""
        killed = []
        for child in self.children:
            pid = child.popen.pid
            if child.popen.poll() is not None:
                continue
            if self.ask(child.name):
                self._last_ok[child.name] = (pid, self.clock())
                continue
            last_pid, last_ok = self._last_ok.get(child.name, (None, 0.0))
            now = self.clock()
            if last_pid == pid and now - last_ok >= HUNG_AFTER_S and not self.stopped.is_set():
                child.hung = f"no health answer for {now - last_ok:.1f} s"
                log.warning("%s (pid %d) is hung: %s; killing it", child.name, pid, child.hung)
                self.kill(child)
                killed.append(child.name)
        return killed

    def run(self) -> None:
        while not self.stopped.wait(HEALTH_PERIOD_S):
            self.check()


@dataclass
class Restart:
    """One restart, as listed in summary.json `restarts`."""

    process: str
    exit: str  # how the old one ended, e.g. "killed by SIGKILL"
    detected_wall_unix_s: float
    pid: int  # of the new process
    count: int  # restarts of this process so far


class Restarter:
    """Watches restartable children in threads (a blocking wait: the exit is noticed at once) and
    spawns each again with its own arguments (plus `--part N` for the recorder).

    allowed() is asked before every restart (False once the run stops or the world is gone);
    spawn(child, extra_args) starts the process again and returns the new Popen; on_restart(Restart)
    records it. Restarts and the run's shutdown are serialised by `lock`.
    """

    def __init__(self, allowed: Callable[[], bool], spawn: Callable, on_restart: Callable[[Restart], None],
                 describe_exit: Callable[[int], str], lock: threading.Lock, max_restarts: int = MAX_RESTARTS):
        self.allowed = allowed
        self.spawn = spawn
        self.on_restart = on_restart
        self.describe_exit = describe_exit
        self.lock = lock
        self.max_restarts = max_restarts
        self.counts: dict[str, int] = {}

    def watch(self, child) -> None:
        """Restart `child` (name, popen, cmd) whenever it exits, while allowed()."""
        threading.Thread(target=self._keep, args=(child,), name=f"keep-{child.name}", daemon=True).start()

    def _keep(self, child) -> None:
        while True:
            code = child.popen.wait()
            restart = self._restart(child, code)
            if restart is None:
                return
            self.on_restart(restart)

    def _restart(self, child, code: int) -> Restart | None:
        detected_unix_s = time.time()
        how = self.describe_exit(code)
        if getattr(child, "hung", None):  # killed by the health watchdog (HealthWatch)
            how, child.hung = f"hung: {child.hung}", None
        with self.lock:
            if not self.allowed():
                return None
            count = self.counts.get(child.name, 0)
            if count >= self.max_restarts:
                log.error("%s exited (%s) after %d restarts: not restarting it again", child.name, how, count)
                return None
            self.counts[child.name] = count + 1
            extra = ["--part", str(count + 1)] if child.name == Role.RECORDER else []
            child.popen = self.spawn(child, extra)
        log.warning("%s exited (%s): restarted as pid %d", child.name, how, child.popen.pid)
        return Restart(child.name, how, detected_unix_s, child.popen.pid, count + 1)
