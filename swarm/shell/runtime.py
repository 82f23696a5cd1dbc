"""What every process of a run shares: the run directory layout, logging, the process registry, signals."""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from swarm.protocol import access, auth

RUNS_DIR = Path("runs")


class UsageError(Exception):
    """A bad flag, value or file: reported as one line, exit status 2, nothing started."""


@dataclass(frozen=True)
class RunDir:
    """runs/<run_id>/: scenario.toml, summary.json, recording.rrd, logs/<process>.log, procs/<process>.json."""

    path: Path

    @property
    def run_id(self) -> str:
        info = self.read_info()
        return info.get("run_id", self.path.name) if info else self.path.name

    @property
    def scenario(self) -> Path:
        return self.path / "scenario.toml"

    @property
    def summary(self) -> Path:
        return self.path / "summary.json"

    @property
    def recording(self) -> Path:
        return self.path / "recording.rrd"

    def recording_part(self, part: int) -> Path:
        """recording.rrd (part 0), then recording-<n>.rrd for each continuation by a restarted recorder
        (same rerun recording id: open them together and rerun merges them)."""
        return self.recording if part == 0 else self.path / f"recording-{part}.rrd"

    def next_recording_part(self, at_least: int = 0) -> int:
        """The first part number >= at_least with no file yet (a recorder that rolls over, or one
        restarted after it did, never overwrites a part)."""
        part = at_least
        while self.recording_part(part).exists():
            part += 1
        return part

    def recording_parts(self) -> list[Path]:
        """Every part of the run's recording on disk, in order."""
        parts = [p for p in self.path.glob("recording-*.rrd") if p.stem.split("-", 1)[1].isdigit()]
        parts.sort(key=lambda p: int(p.stem.split("-", 1)[1]))
        return ([self.recording] if self.recording.exists() else []) + parts

    @property
    def logs(self) -> Path:
        return self.path / "logs"

    @property
    def procs(self) -> Path:
        return self.path / "procs"

    @property
    def info_file(self) -> Path:
        return self.path / "run.json"

    @property
    def states(self) -> Path:
        """states.npz: `states` (rows, 10) with `columns`; `separation` (ticks, 2) [sim_time_s, m];
        `plans` (plans, 5) with `plan_columns`: tick, id, solve_ms (NaN: coasted, no solve), ok, tracking_error_m."""
        return self.path / "states.npz"

    @property
    def roster(self) -> Path:
        """drones.json: every drone the world flies or has queued and its agent (Arbiter.roster),
        rewritten by the world at each join, rejoin, leave and loss (so a drone's `state` there is
        as of then): for `swarm ls` and the summary's goals."""
        return self.path / "drones.json"

    @property
    def world_stats(self) -> Path:
        return self.path / "world_stats.json"

    def create(self) -> RunDir:
        """Make the directory and mint the run's secrets (idempotent): the service key its own
        processes share (swarm.protocol.auth) and a bus password for each role (swarm.protocol.access),
        in files only the owner can read."""
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs.mkdir(parents=True, exist_ok=True)
        if not self.service_key_file.exists():
            _write_private(self.service_key_file, auth.new_key())
        if not self.bus_users_file.exists():
            users = "".join(f"{role}:{secrets.token_urlsafe(24)}\n" for role in access.ROLES)
            _write_private(self.bus_users_file, users.encode())
        return self

    @property
    def bus_users_file(self) -> Path:
        """The world's router accepts the sessions that log in with a `user:password` of this file."""
        return self.path / "bus-users.txt"

    def bus_login(self, role: str) -> tuple[str, str] | None:
        """(user, password) of `role` on the run's bus, or None if the run has no password for it."""
        try:
            lines = self.bus_users_file.read_text().splitlines()
        except OSError:
            return None
        for line in lines:
            user, _, password = line.partition(":")
            if user == role and password:
                return user, password
        return None

    @property
    def agent_client_file(self) -> Path:
        """A zenoh client configuration that logs in as an agent (`swarm agent --zenoh-config`): what an
        agent on another host needs, with the certificate authority when the run listens on TLS."""
        return self.path / "agent-client.json5"

    @property
    def tls_dir(self) -> Path:
        """tls/: the run's certificate authority (ca.pem) and its router's certificate and key."""
        return self.path / "tls"

    @property
    def service_key_file(self) -> Path:
        return self.path / "service.key"

    def service_key(self) -> bytes:
        """The key the world tags its states with for the run's services (b"" if there is none)."""
        try:
            return self.service_key_file.read_bytes()
        except OSError:
            return b""

    def write_info(self, **info) -> None:
        write_json_atomic(self.info_file, info)

    def read_info(self) -> dict | None:
        try:
            return json.loads(self.info_file.read_text())
        except (OSError, ValueError):
            return None

    def log_file(self, process_name: str) -> Path:
        return self.logs / f"{process_name}.log"

    def register(self, role: str, drone_id: int | None = None) -> Path:
        """Announce this process (role, id, pid, host) so `swarm ls` and `swarm kill` can find it."""
        name = process_name(role, drone_id)
        path = self.procs / f"{name}.json"
        self.procs.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, {"role": role, "id": drone_id, "pid": os.getpid(), "host": socket.gethostname(),
                                 "started_unix_s": time.time()})
        return path

    def record_signal(self, drone_id: int, signal_name: str, pid: int, sent_unix_s: float, source: str = "swarm kill") -> None:
        """Append to kills.jsonl that an agent was signalled (KILL, STOP, CONT, TERM) at sent_unix_s: the
        start of the detection latency of whatever fault follows."""
        record = {"id": drone_id, "signal": signal_name, "pid": pid, "wall_unix_s": sent_unix_s, "source": source}
        with (self.path / "kills.jsonl").open("a") as log_file:
            log_file.write(json.dumps(record) + "\n")

    def processes(self) -> list[dict]:
        out = []
        for path in sorted(self.procs.glob("*.json")):
            try:
                out.append(json.loads(path.read_text()))
            except (OSError, ValueError):
                continue
        return out


def process_name(role: str, drone_id: int | None = None) -> str:
    return role if drone_id is None else f"{role}-{drone_id}"


def _write_private(path: Path, data: bytes) -> None:
    """Create `path` readable and writable by the owner only (never another mode, even for a moment)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def write_json_atomic(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)


def latest_run(runs_dir: Path = RUNS_DIR) -> RunDir | None:
    """The most recently started run under runs_dir (by its run.json), or None."""
    candidates = [p for p in runs_dir.glob("*/run.json")] if runs_dir.exists() else []
    if not candidates:
        return None
    return RunDir(max(candidates, key=lambda p: p.stat().st_mtime).parent)


def setup_logging(name: str, level: int = logging.INFO) -> logging.Logger:
    """Log lines to stderr (the supervisor writes each child's stderr to logs/<name>.log)."""
    logging.basicConfig(level=level, stream=sys.stderr, format=f"%(asctime)s {name} %(levelname)s %(message)s")
    return logging.getLogger(name)


def stop_on_signals(stop: threading.Event, signals=(signal.SIGTERM, signal.SIGINT)) -> None:
    """Set `stop` on SIGTERM/SIGINT so the main loop can leave cleanly."""

    def handler(signum, _frame):
        stop.set()

    for sig in signals:
        signal.signal(sig, handler)


class OncePerKind:
    """Counts rejected inputs by kind and logs only the first of each kind."""

    def __init__(self, logger: logging.Logger, what: str):
        self.logger = logger
        self.what = what
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def __call__(self, kind: str, detail: str) -> None:
        with self._lock:
            first = kind not in self.counts
            self.counts[kind] = self.counts.get(kind, 0) + 1
        if first:
            self.logger.warning("rejected %s (%s): %s; further ones of this kind are only counted", self.what, kind, detail)

    def unpack(self, message_type, payload: bytes):
        """`message_type.unpack(payload)`, or None after counting and (once per kind) logging why not."""
        from swarm.protocol import wire  # the message schema; runtime itself needs no msgpack

        try:
            return message_type.unpack(payload)
        except wire.WireError as err:
            self(err.kind, str(err))
            return None

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def parse_vec3(text: str) -> tuple[float, float, float]:
    """'X,Y,Z' -> three finite floats; ValueError with a short reason otherwise."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"expected X,Y,Z, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"expected three numbers X,Y,Z, got {text!r}") from None
    if not all(abs(v) < 1e6 for v in values):  # also rejects nan and inf
        raise ValueError(f"coordinates must be finite, got {text!r}")
    return values  # type: ignore[return-value]
