"""Open a run's recording in a browser: Rerun's web viewer on 127.0.0.1, the file served beside it.

``make view RUN=outputs/DATE/TIME`` (or ``python -m nnmpc.viz.web RUN_DIR_OR_RRD``) prints a URL
to open; Ctrl-C stops everything it started.

How (and why this way):

- The ``.rrd`` file is served over HTTP by a small server in this process (127.0.0.1, a free
  port, only that file, with CORS so that the viewer's page may fetch it), and ``rerun
  --serve-web --bind 127.0.0.1 <that URL>`` hosts only the viewer's page. Handing ``rerun`` the
  file itself instead starts its gRPC proxy, which in rerun 0.41 keeps one core busy while idle
  (measured: 100 % of a core with no viewer connected; 0 % this way).
- ``rerun`` on PATH is a Python script that runs the real viewer binary (``rerun_cli``) as its
  child, and killing the script leaves the child running. :class:`WebViewer` starts it in its own
  session, remembers both pids, and stops the child, then the script, each by its pid.
- The URL asks for ``renderer=webgl``: with the default WebGPU renderer, browsers that draw in
  software (headless Chromium, machines without a GPU) may crash the viewer ("Rerun has crashed
  … createBuffer failed … is too large").
"""

from __future__ import annotations

import argparse
import functools
import http.server
import logging
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import quote

import psutil

log = logging.getLogger(__name__)

LOCALHOST = "127.0.0.1"


def free_port(host: str = LOCALHOST) -> int:
    """A TCP port that nothing listens on right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def rerun_executable() -> str:
    """The ``rerun`` command of this environment (beside the interpreter), else the one on PATH."""
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("rerun: the command is not installed (it comes with rerun-sdk)")
    return found


class _OneFileHandler(http.server.BaseHTTPRequestHandler):
    """Serves ``/<name>`` of one file (GET/HEAD), with CORS for the viewer's page; 404 otherwise."""

    def __init__(self, *args, file: Path, **kwargs):
        self.file = file
        super().__init__(*args, **kwargs)

    def _head(self) -> bool:
        if self.path.split("?", 1)[0] != f"/{self.file.name}":
            self.send_error(404)
            return False
        self.send_response(200)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Length", str(self.file.stat().st_size))
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        return True

    def do_HEAD(self) -> None:
        self._head()

    def do_GET(self) -> None:
        if self._head():
            with self.file.open("rb") as f:
                shutil.copyfileobj(f, self.wfile)

    def log_message(self, format: str, *args) -> None:
        log.debug("file server: " + format, *args)


class WebViewer:
    """Rerun's web viewer for one ``.rrd`` file, on 127.0.0.1 only (a context manager).

    Args:
        rrd: the recording.
        web_port: the viewer page's port (0: a free one).
        renderer: the viewer's graphics backend in the URL (``webgl``; ``None``: the viewer's default).
        startup_timeout: seconds to wait for the viewer's port to open.

    Attributes (after :meth:`start`): ``url`` to open, ``file_url`` the served recording,
    ``pids`` of the processes started (the ``rerun`` script and its viewer binary).
    """

    def __init__(self, rrd: str | Path, web_port: int = 0, renderer: str | None = "webgl",
                 startup_timeout: float = 30.0):
        self.rrd = Path(rrd).resolve()
        if not self.rrd.is_file():
            raise FileNotFoundError(f"{self.rrd}: no such recording")
        self.web_port = int(web_port)
        self.renderer = renderer
        self.startup_timeout = float(startup_timeout)
        self.url = ""
        self.file_url = ""
        self.pids: list[int] = []
        self._proc: subprocess.Popen | None = None
        self._children: list = []
        self._server: http.server.ThreadingHTTPServer | None = None

    def start(self) -> str:
        """Serve the file, start the viewer, wait until its page answers; returns the URL."""
        handler = functools.partial(_OneFileHandler, file=self.rrd)
        self._server = http.server.ThreadingHTTPServer((LOCALHOST, 0), handler)
        self._server.daemon_threads = True
        threading.Thread(target=self._server.serve_forever, name="rrd-file-server", daemon=True).start()
        self.file_url = f"http://{LOCALHOST}:{self._server.server_address[1]}/{quote(self.rrd.name)}"
        port = self.web_port or free_port()
        cmd = [rerun_executable(), "--serve-web", "--bind", LOCALHOST, "--web-viewer-port", str(port),
               self.file_url]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE, start_new_session=True)
        deadline = time.monotonic() + self.startup_timeout
        while True:
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode(errors="replace") if self._proc.stderr else ""
                self.stop()
                raise RuntimeError(f"rerun --serve-web exited with status {self._proc.returncode}: {err[-2000:]}")
            try:
                socket.create_connection((LOCALHOST, port), timeout=0.5).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    self.stop()
                    raise TimeoutError(f"rerun's web viewer did not open port {port} "
                                       f"in {self.startup_timeout} s") from None
                time.sleep(0.1)
        self._children = psutil.Process(self._proc.pid).children(recursive=True)
        self.pids = [self._proc.pid, *(c.pid for c in self._children)]
        query = f"url={quote(self.file_url, safe='')}" + (f"&renderer={self.renderer}" if self.renderer else "")
        self.url = f"http://{LOCALHOST}:{port}/?{query}"
        return self.url

    @property
    def running(self) -> bool:
        """The viewer process is alive."""
        return self._proc is not None and self._proc.poll() is None

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the viewer binary, then the ``rerun`` script (each by its pid), then the file server."""
        for child in self._children:
            try:
                child.terminate()
            except psutil.NoSuchProcess:
                continue
        _, alive = psutil.wait_procs(self._children, timeout=timeout)
        for child in alive:
            child.kill()
        if self._proc is not None:
            try:
                self._proc.wait(timeout=timeout)  # the script ends when its child has
            except subprocess.TimeoutExpired:
                self._proc.terminate()
                try:
                    self._proc.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait()
            if self._proc.stderr is not None:
                self._proc.stderr.close()
        self._children = []
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def __enter__(self) -> WebViewer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _recording_path(arg: str) -> Path:
    p = Path(arg)
    return p / "run.rrd" if p.is_dir() else p


def main(argv: list[str] | None = None) -> None:
    """``python -m nnmpc.viz.web RUN_DIR_OR_RRD``: serve it and wait for Ctrl-C."""
    ap = argparse.ArgumentParser(prog="python -m nnmpc.viz.web", description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run directory (its run.rrd) or an .rrd file")
    ap.add_argument("--port", type=int, default=0, help="the viewer page's port (default: a free one)")
    ap.add_argument("--renderer", default="webgl", help="webgl (default; safe with software rendering) or webgpu")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        viewer = WebViewer(_recording_path(args.run), args.port, args.renderer or None)
        url = viewer.start()
    except (FileNotFoundError, RuntimeError, TimeoutError) as exc:
        raise SystemExit(f"nnmpc view: {exc}") from None
    log.info("Open %s\n(Ctrl-C stops the viewer; served on 127.0.0.1 only)", url)
    try:
        while viewer.running:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()


if __name__ == "__main__":
    main()
