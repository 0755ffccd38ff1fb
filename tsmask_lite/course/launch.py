"""Open the course in JupyterLab: ``make course`` runs ``python -m tsmask_lite.course.launch``.

A plain ``jupyter lab`` fails in three places where students often are; the launcher handles each:

* **As root** (containers, WSL): JupyterLab refuses to start as root unless given ``--allow-root``.
  The launcher adds that flag when the effective user id is 0.
* **Without a display** (a server, a container, SSH): there is no browser to open, and Python's
  ``webbrowser`` may pick a text browser that takes over the terminal. On Linux and other Unix
  systems without ``DISPLAY`` or ``WAYLAND_DISPLAY`` the launcher passes ``--no-browser``.
  Everywhere, once the server answers, it prints the address with its token, so that you can
  paste it into a browser.
* **On a port already in use**: the launcher takes the first free port on 127.0.0.1 from 8888 up.
  JupyterLab then gets that port with its own port search turned off, so the printed address is
  always the one the server listens on. If another program takes the port in the moment between
  the check and the start, the launcher tries the next free port.

The server listens on 127.0.0.1 only. Arguments the launcher does not know go to JupyterLab
unchanged and come after its own, so they win (``make course JUPYTER_ARGS=--ip=0.0.0.0`` serves
a container's published port). The token is ``JUPYTER_TOKEN`` if you set one, else a fresh
random one; it reaches JupyterLab through the environment, not the command line.
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

DEFAULT_PORT = 8888
HOST = "127.0.0.1"
PORTS_TO_TRY = 50   # as many as JupyterLab's own search would try
STARTS_TO_TRY = 3   # fresh starts when another program takes the chosen port first


def port_is_free(port: int, host: str = HOST) -> bool:
    """Whether a server could listen on ``host:port`` now (checked the way Tornado binds)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        if os.name == "posix":   # as Tornado does: a port whose old connections linger in TIME_WAIT is free
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError:
            return False
    return True


def first_free_port(start: int = DEFAULT_PORT, tries: int = PORTS_TO_TRY) -> int:
    """The first port from ``start`` up that :func:`port_is_free` accepts; ``OSError`` if none is."""
    for port in range(start, start + tries):
        if port_is_free(port):
            return port
    raise OSError(f"no free port on {HOST} between {start} and {start + tries - 1}")


def has_display() -> bool:
    """Whether a browser window can open: always on macOS and Windows, else only with an X or Wayland display."""
    if sys.platform == "darwin" or os.name == "nt":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def is_root() -> bool:
    """Whether this process runs as root (``os.geteuid`` is 0; never on Windows)."""
    return hasattr(os, "geteuid") and os.geteuid() == 0


def lab_command(port: int, notebooks: str, extra: list[str]) -> list[str]:
    """The JupyterLab command line for this machine: its own flags first, ``extra`` last (they win)."""
    command = [sys.executable, "-m", "jupyterlab",
               f"--ServerApp.ip={HOST}", f"--ServerApp.port={port}", "--ServerApp.port_retries=0",
               f"--ServerApp.root_dir={notebooks}"]
    if is_root():
        command.append("--allow-root")
    if not has_display():
        command.append("--no-browser")
    return command + extra


def wait_until_serving(server: subprocess.Popen, port: int, token: str, poll_s: float = 0.25) -> bool:
    """Wait until the server at ``port`` answers an authenticated status request (True) or exits (False).

    A 200 with this token proves that the server on the port is ours, not another program's.
    """
    request = urllib.request.Request(f"http://{HOST}:{port}/api/status", headers={"Authorization": f"token {token}"})
    while server.poll() is None:
        try:
            with urllib.request.urlopen(request, timeout=2) as response:
                if response.status == 200:
                    return True
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(poll_s)
    return False


def print_banner(url: str, notes: list[str]) -> None:
    """Print the address to open, with what the launcher adapted to, where it stands out in the log."""
    rule = "=" * 78
    lines = ["", rule, "The course is running. Open this address in your browser:", "", f"    {url}", ""]
    lines += [f"  ({note})" for note in notes]
    lines += ["  Stop the server with Ctrl-C (twice) in this terminal.", rule, ""]
    print("\n".join(lines), flush=True)


def serve(command: list[str], env: dict[str, str], port: int, token: str, notes: list[str]) -> int | None:
    """Run one JupyterLab server until it stops and return its exit status; None if another program took the port."""
    server = subprocess.Popen(command, env=env)
    # Ctrl-C reaches JupyterLab as well (same terminal), which asks before it stops: the launcher waits.
    signal.signal(signal.SIGINT, lambda *_: None)
    # A polite stop of the launcher (kill, CI) stops the server too instead of orphaning it.
    signal.signal(signal.SIGTERM, lambda *_: server.terminate())
    if wait_until_serving(server, port, token):
        print_banner(f"http://{HOST}:{port}/lab?token={token}", notes)
        return server.wait()
    code = server.wait()
    return code if port_is_free(port) else None   # a free port: it failed for another reason, JupyterLab said which


def main(argv: list[str] | None = None) -> int:
    """Start JupyterLab on the course's notebooks; return its exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0],
                                     epilog="Other arguments are passed to JupyterLab.")
    parser.add_argument("--notebooks", default="notebooks", help="folder JupyterLab opens (default: %(default)s)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="first port to try (default: %(default)s)")
    args, extra = parser.parse_known_args(argv)

    token = os.environ.get("JUPYTER_TOKEN") or secrets.token_hex(24)
    env = {**os.environ, "JUPYTER_TOKEN": token}
    notes = []
    if is_root():
        notes.append("running as root: started with --allow-root")
    if not has_display():
        notes.append("no display found: no browser opened; paste the address into one")

    start = args.port
    for _ in range(STARTS_TO_TRY):
        port = first_free_port(start)
        moved = [f"port {args.port} is in use: serving on {port}"] if port != args.port else []
        code = serve(lab_command(port, args.notebooks, extra), env, port, token, notes + moved)
        if code is not None:
            return code
        print(f"port {port} was taken while JupyterLab started; trying the next free one", file=sys.stderr)
        start = port + 1
    return 1


if __name__ == "__main__":
    sys.exit(main())
