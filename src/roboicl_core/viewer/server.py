"""Serving a run directory on 127.0.0.1 with byte ranges, rebuilding an episode page when it is stale."""

from __future__ import annotations

import os
import re
import threading
from functools import partial
from http import HTTPStatus
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from ..artifacts import read_jsonl
from .pages import write_episode_page, write_report
from .read import PAGE, check_run_dir


class _Handler(SimpleHTTPRequestHandler):
    """Static files from the run directory with byte ranges (video seeking); pages rebuilt when stale."""

    run_dir: Path

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the stdlib's signature
        pass

    def do_GET(self) -> None:  # noqa: N802
        path = unquote(urlsplit(self.path).path)
        if path in ("/", f"/{PAGE}"):
            write_report(self.run_dir)
            if path == "/":
                self.send_response(HTTPStatus.FOUND)
                self.send_header("Location", f"/{PAGE}")
                self.end_headers()
                return
        m = re.fullmatch(rf"/episodes/([^/]+)/{re.escape(PAGE)}", path)
        if m and (self.run_dir / "episodes" / m.group(1)).is_dir():
            rows = {r.get("key"): r for r in read_jsonl(self.run_dir / "results.jsonl")}
            write_episode_page(self.run_dir, m.group(1), rows.get(m.group(1)))
        if "Range" in self.headers and not path.endswith(".html"):
            return self._send_range(path)
        super().do_GET()

    def _send_range(self, path: str) -> None:
        file = Path(self.translate_path(path))
        m = re.fullmatch(r"bytes=(\d*)-(\d*)", self.headers["Range"].strip())
        if not file.is_file() or not m or not (m.group(1) or m.group(2)):
            return super().do_GET()
        size = file.stat().st_size
        if m.group(1):
            start = int(m.group(1))
            end = min(int(m.group(2)), size - 1) if m.group(2) else size - 1
        else:
            start, end = max(0, size - int(m.group(2))), size - 1
        if start >= size or start > end:
            self.send_response(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE)
            self.send_header("Content-Range", f"bytes */{size}")
            self.end_headers()
            return
        self.send_response(HTTPStatus.PARTIAL_CONTENT)
        self.send_header("Content-Type", self.guess_type(str(file)))
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.end_headers()
        with open(file, "rb") as fh:
            fh.seek(start)
            remaining = end - start + 1
            while remaining > 0:
                chunk = fh.read(min(1 << 16, remaining))
                if not chunk:
                    break
                self.wfile.write(chunk)
                remaining -= len(chunk)

    def end_headers(self) -> None:
        if not self.headers.get("Range"):
            self.send_header("Accept-Ranges", "bytes")
        # Pages change while a run is in progress; blobs never change (content-addressed).
        if self.path.endswith(".html") or self.path == "/":
            self.send_header("Cache-Control", "no-cache")
        super().end_headers()


def serve(run_dir: str | os.PathLike[str], port: int = 0, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """An HTTP server for the run directory on ``host:port`` (0 picks a free port); call serve_forever."""
    run_dir = check_run_dir(run_dir).resolve()
    handler = type("RunHandler", (_Handler,), {"run_dir": run_dir})
    server = ThreadingHTTPServer((host, port), partial(handler, directory=str(run_dir)))
    server.daemon_threads = True
    return server


def serve_in_thread(run_dir: str | os.PathLike[str],
                    port: int = 0) -> tuple[ThreadingHTTPServer, threading.Thread]:
    """``serve`` on a daemon thread (tests, notebooks); stop it with ``shutdown()``."""
    server = serve(run_dir, port)
    thread = threading.Thread(target=server.serve_forever, name="roboicl-viewer", daemon=True)
    thread.start()
    return server, thread
