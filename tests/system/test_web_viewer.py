"""`swarm view --web` and `swarm up --viewer web`: rerun's web viewer served from here, opened in a real
headless Chromium (software GL), its screenshot checked for the drones' colours in the 3-D view."""

from __future__ import annotations

import io
import os
import shutil
import signal
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from swarm.recording.writer import DRONE_PALETTE_RGB
from tests.system.processes import kill_run_processes, swarm_cmd

BROWSER_ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-quic",
                "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 800}
WORLD_VIEW = (slice(60, 640), slice(200, 660))  # rows, columns of the 3-D view in the default blueprint
COLOUR_TOLERANCE = 40  # per channel: shading and blending move the drawn colours a little
# each of the two drones' colour (its box, trail and plan) drawn on at least this many pixels: 118 and 127
# at the end of the 2-drone run, where they are far apart and no plane is drawn (before issue 26 every
# plane of every stage was, in the drone's colour, and 150 was the threshold); an empty view has none
MIN_PIXELS = 80


def _serve(tmp_path, *args: str) -> tuple[subprocess.Popen, str]:
    """`swarm view --web ...` in the background; (process, the URL it says to open)."""
    proc = subprocess.Popen(swarm_cmd("view", "--web", *args), cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + 60
    for line in proc.stdout:
        if line.startswith("open "):
            return proc, line.split(maxsplit=1)[1].strip()
        assert time.monotonic() < deadline
    raise AssertionError(f"swarm view --web printed no URL (status {proc.wait()})")


def _pids_serving(port: int) -> list[int]:
    """Processes whose command line serves the web viewer on `port`."""
    pids = []
    for proc_dir in Path("/proc").glob("[0-9]*"):
        try:
            cmdline = (proc_dir / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"--web-viewer-port" in cmdline and str(port).encode() in cmdline:
            pids.append(int(proc_dir.name))
    return pids


def _drone_pixels(png: bytes) -> list[int]:
    """How many pixels of the 3-D view are each of the first drones' colours."""
    from matplotlib import image

    rgb = (image.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)[WORLD_VIEW]
    return [int(np.sum(np.all(np.abs(rgb - colour.astype(int)) <= COLOUR_TOLERANCE, axis=-1)))
            for colour in DRONE_PALETTE_RGB[:2]]


@pytest.fixture(scope="module")
def chromium() -> str:
    """The path of the headless browser; skips, saying why, without one or without playwright (decided when a
    test asks for it, before its run is flown, not when the module is imported)."""
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("no chromium here (Debian: apt-get install chromium)")
    return path


@pytest.fixture(scope="module")
def flown_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("webrun")
    try:
        done = subprocess.run(swarm_cmd("up", "--drones", "2", "--until-done", "--quiet", "--run-dir", str(root / "run")),
                              cwd=root, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    finally:
        kill_run_processes(root)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return root / "run"


def _stops_serving(port: int, within_s: float = 10.0) -> bool:
    """Whether nothing serves `port` any more within within_s (the server goes a moment after the viewer)."""
    deadline = time.monotonic() + within_s
    while _pids_serving(port) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not _pids_serving(port)


def _stop_for_good(proc: subprocess.Popen, port: int) -> None:
    """After a test, however it ended: the viewer and any server it left on `port` are gone."""
    if proc.poll() is None:
        proc.kill()
    for pid in _pids_serving(port):
        os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_web_viewer_shows_the_drones_in_a_headless_browser_and_ctrl_c_leaves_nothing(tmp_path, chromium, flown_run):
    from playwright import sync_api as playwright
    proc, url = _serve(tmp_path, str(flown_run))
    port = int(url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
    try:
        with urllib.request.urlopen(url, timeout=10) as page:
            assert page.status == 200
        counts = [0, 0]
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(url)
            deadline = time.monotonic() + 150  # the viewer's WebAssembly compiles in software
            while time.monotonic() < deadline:
                time.sleep(3)
                shot = page.screenshot()
                counts = _drone_pixels(shot)
                if min(counts) >= MIN_PIXELS:
                    break
            (tmp_path / "viewer.png").write_bytes(shot)
            browser.close()
        assert min(counts) >= MIN_PIXELS, f"drone colours in the 3-D view: {counts} (see {tmp_path / 'viewer.png'})"
        assert _pids_serving(port)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
        assert _stops_serving(port)
    finally:
        _stop_for_good(proc, port)


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_live_run_streams_to_a_web_viewer_that_stops_with_the_run(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(swarm_cmd("up", "--drones", "2", "--until-done", "--quiet", "--viewer", "web",
                                      "--run-dir", str(run_dir)), cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
    try:
        url = None
        for line in proc.stdout:
            if line.startswith("live web viewer: "):
                url = line.split(": ", 1)[1].strip()
                with urllib.request.urlopen(url, timeout=10) as page:
                    assert page.status == 200
                break
        assert url is not None, "no URL printed"
        output = proc.stdout.read()
        assert proc.wait(120) == 0, output[-2000:]
        port = int(url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
        assert not _pids_serving(port)  # the live viewer ends with the run; swarm view --web shows it again
        assert (run_dir / "recording.rrd").is_file()
    finally:
        if proc.poll() is None:
            proc.kill()
        kill_run_processes(tmp_path)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_terminated_web_viewer_leaves_no_server_behind(tmp_path, flown_run):
    """A TERM (kill, timeout, a service manager) stops `swarm view --web` like Ctrl-C: its rerun server runs
    in a session of its own and was left serving, and spinning, after one."""
    proc, url = _serve(tmp_path, str(flown_run))
    port = int(url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
    try:
        assert _pids_serving(port)
        proc.terminate()
        assert proc.wait(30) == 0
        assert _stops_serving(port)
    finally:
        _stop_for_good(proc, port)


def test_view_flags_are_checked_before_anything_starts(tmp_path):
    for args, words in ((("view", "--web", "--port", "0", str(tmp_path)), "not a port number"),
                        (("view", "--web", "--listen", "somewhere", str(tmp_path)), "not an IPv4 address"),
                        (("view", "--port", "9000", str(tmp_path)), "are for --web"),
                        (("up", "--viewer", "browser"), "invalid choice")):
        done = subprocess.run(swarm_cmd(*args), cwd=tmp_path, capture_output=True, text=True, timeout=60,
                              stdin=subprocess.DEVNULL)
        assert done.returncode == 2 and words in done.stderr, (args, done.stderr)
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
