"""`make course`, the README's first command, opens the course: the server answers /lab on 127.0.0.1
with the token it prints, as root and without a display (as CI runs), and on a busy default port.

Each case runs the real command in its own process group, reads the address from its output, and
stops the whole group at the end; every wait has a deadline, so a server that never starts fails
the test instead of hanging it.
"""

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from tsmask_lite.course.launch import DEFAULT_PORT, HOST

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 180   # JupyterLab starts in 5-10 s on a quiet 2-core machine; generous for a loaded one
STOP_TIMEOUT_S = 30
URL = re.compile(r"http://127\.0\.0\.1:(\d+)/lab\?token=(\w+)")

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="make and process groups: Linux and macOS")


@pytest.fixture(scope="module", autouse=True)
def venv_is_set_up():
    """`make course` must find the set-up done, as it is after `make test`'s own set-up step."""
    stamp = ROOT / ".venv" / ".installed"
    if not stamp.exists():
        pytest.fail("run `make setup` first: the test starts `make course` with .venv set up")
    up_to_date = subprocess.run(["make", "-q", ".venv/.installed"], cwd=ROOT, capture_output=True, timeout=60)
    assert up_to_date.returncode == 0, (
        ".venv/.installed is older than pyproject.toml or the Makefile, so `make course` would reinstall: "
        "run `make setup` first")


def _clean_env(tmp_path: Path) -> dict[str, str]:
    """The student's environment, less what would change the launch: a token, a display, an outer make."""
    env = {k: v for k, v in os.environ.items()
           if k not in {"JUPYTER_TOKEN", "DISPLAY", "WAYLAND_DISPLAY", "MAKEFLAGS", "MAKELEVEL", "MFLAGS"}}
    env["JUPYTER_RUNTIME_DIR"] = str(tmp_path / "runtime")   # the server's connection files, not the user's
    return env


def _reader(stream, lines: queue.Queue) -> None:
    for line in iter(stream.readline, ""):
        lines.put(line)
    lines.put(None)


class Course:
    """`make course` running in its own process group, with its output collected line by line."""

    def __init__(self, env: dict[str, str]):
        self.proc = subprocess.Popen(["make", "course"], cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.pgid = os.getpgid(self.proc.pid)
        self.lines: queue.Queue = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=_reader, args=(self.proc.stdout, self.lines), daemon=True).start()

    def wait_for_url(self) -> tuple[int, str]:
        """The port and token of the address the launcher prints once the server answers."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=1)
            except queue.Empty:
                continue
            if line is None:
                break
            self.output.append(line)
            if "The course is running" in line:
                # the address follows the heading within a few lines
                for _ in range(5):
                    line = self.lines.get(timeout=10)
                    self.output.append(line or "")
                    match = URL.search(line or "")
                    if match:
                        return int(match.group(1)), match.group(2)
        pytest.fail(f"`make course` printed no address within {START_TIMEOUT_S} s:\n{self.text()}")

    def text(self) -> str:
        """Everything the command printed so far."""
        while True:
            try:
                line = self.lines.get_nowait()
            except queue.Empty:
                break
            if line is not None:
                self.output.append(line)
        return "".join(self.output)

    def stop(self) -> None:
        """SIGTERM to the whole group (make, launcher, JupyterLab); SIGKILL what is left after the deadline."""
        if self.proc.poll() is None:
            os.killpg(self.pgid, signal.SIGTERM)
        try:
            self.proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pass
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while _group_alive(self.pgid) and time.monotonic() < deadline:
            time.sleep(0.2)
        if _group_alive(self.pgid):
            os.killpg(self.pgid, signal.SIGKILL)
            self.proc.wait(timeout=STOP_TIMEOUT_S)
            pytest.fail("processes of `make course` outlived SIGTERM by 30 s (killed)")


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _get(url: str, token: str | None = None) -> tuple[int, str]:
    """Status and final URL of a GET (redirects followed); HTTP errors are returned, not raised."""
    headers = {"Authorization": f"token {token}"} if token else {}
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=30) as response:
            return response.status, response.url
    except urllib.error.HTTPError as error:
        return error.code, url


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(2)
        return s.connect_ex((HOST, port)) == 0


def _open_course(tmp_path: Path) -> tuple[int, str]:
    """Run `make course`, check /lab and the token, stop it, check nothing is left; return port and output."""
    course = Course(_clean_env(tmp_path))
    try:
        port, token = course.wait_for_url()
        status, final = _get(f"http://{HOST}:{port}/lab?token={token}")
        assert status == 200 and final.split("?")[0].endswith("/lab"), (status, final)
        assert _get(f"http://{HOST}:{port}/api/status")[0] == 403, "the API must want the token"
        assert _get(f"http://{HOST}:{port}/api/status", token)[0] == 200
    finally:
        course.stop()
    output = course.text()
    assert not _listening(port), f"port {port} still served after the stop"
    assert "pip install" not in output and " -m venv " not in output, f"setup was not a no-op:\n{output}"
    if os.geteuid() == 0:
        assert "running as root: started with --allow-root" in output
        assert "Running as root is not recommended" not in output
    assert "no display found: no browser opened" in output
    return port, output


def test_make_course_serves_lab(tmp_path):
    port, _ = _open_course(tmp_path)
    assert port >= DEFAULT_PORT


def test_make_course_moves_off_a_busy_default_port(tmp_path):
    holder = socket.socket()
    # as a real server binds (Tornado does too): the first case's closed connections may linger in TIME_WAIT
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        holder.bind((HOST, DEFAULT_PORT))
        holder.listen()
    except OSError:   # another program already holds it: the port is busy all the same
        holder.close()
        holder = None
    try:
        port, output = _open_course(tmp_path)
    finally:
        if holder is not None:
            holder.close()
    assert port != DEFAULT_PORT
    assert f"port {DEFAULT_PORT} is in use: serving on {port}" in output
