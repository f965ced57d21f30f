"""``serve``: the viewer page from a small HTTP server on the loopback
interface (a free port by default), for ``hivox view``.

The server holds one page, built before it starts, and answers ``GET /``
(and ``/index.html``) with it; anything else is 404.  It binds 127.0.0.1
only and answers only requests whose ``Host`` names the loopback address
and its port, so no other machine, and no web page that rebinds a DNS name
to 127.0.0.1, can read the grid.  Ctrl-C stops it cleanly.
"""

from __future__ import annotations

import http.server
import sys
import threading
import webbrowser
from typing import IO, TYPE_CHECKING, Any

from .page import page_html
from .._typing import PathLike

if TYPE_CHECKING:
    from ..grid import BitGrid
    from ..hierarchy import Hierarchy

LOOPBACK = ("127.0.0.1", "localhost", "::1")


class _Handler(http.server.BaseHTTPRequestHandler):
    server_version = "hivox-viewer"

    def _allowed_host(self):
        host = (self.headers.get("Host") or "").strip().lower()
        port = self.server.server_address[1]
        return host in {f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"}

    def _reply(self, head_only):
        if not self._allowed_host():
            self.send_error(403, "hivox viewer: only http://127.0.0.1 may read this page")
            return
        if self.path.split("?", 1)[0] not in ("/", "/index.html"):
            self.send_error(404)
            return
        body = self.server.page
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if not head_only:
            self.wfile.write(body)

    def do_GET(self):  # noqa: N802 - http.server's naming
        self._reply(False)

    def do_HEAD(self):  # noqa: N802
        self._reply(True)

    def log_message(self, format, *args):  # noqa: A002 - quiet: the CLI prints the URL once
        pass


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True
    page: bytes             # the page every GET answers


class ViewerServer:
    """A running viewer server: ``url``, ``port``, ``close()``; a context
    manager.  Returned by ``serve(..., block=False)``."""

    _thread: threading.Thread | None
    host: str
    port: int
    url: str

    def __init__(self, page: str, host: str = "127.0.0.1", port: int = 0) -> None:
        self._httpd = _Server((host, port), _Handler)
        self._httpd.page = page.encode("utf-8")
        self._thread = None
        self.host = host
        self.port = self._httpd.server_address[1]
        self.url = f"http://{'127.0.0.1' if host == 'localhost' else host}:{self.port}/"

    def start(self) -> ViewerServer:
        """Serve in a background (daemon) thread."""
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="hivox-viewer",
                                        daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve in this thread until Ctrl-C (or :meth:`close` from another)."""
        try:
            self._httpd.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            self._httpd.server_close()

    def close(self) -> None:
        """Stop serving and free the port."""
        if self._thread is not None:
            self._httpd.shutdown()
            self._thread.join()
            self._thread = None
        self._httpd.server_close()

    def __enter__(self) -> ViewerServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(obj: BitGrid | Hierarchy | PathLike, *, open_browser: bool = True, port: int = 0,
          host: str = "127.0.0.1", block: bool = True, out: IO[str] | None = None,
          **page_options: Any) -> ViewerServer | None:
    """Serve the viewer of ``obj`` (a BitGrid, Hierarchy or grid file path)
    at ``http://127.0.0.1:PORT/``.

    Parameters
    ----------
    open_browser : bool
        Open the default browser on the page (else only print its URL).
    port : int
        0 (default) picks a free port.
    host : {"127.0.0.1", "localhost", "::1"}
        A loopback address: the viewer is never served to other machines.
    block : bool
        True: serve until Ctrl-C, then return None.  False: serve from a
        background thread and return the :class:`ViewerServer` (call its
        ``close()``).
    out : file, optional
        Where the URL line is printed (default stdout).
    **page_options
        As for :func:`hivox.viewer.page_html`.
    """
    if host not in LOOPBACK:
        raise ValueError(f"`host` must be a loopback address ({', '.join(LOOPBACK)}), got {host!r}")
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"`port` must be an integer in 0..65535, got {port!r}")
    page = page_html(obj, **page_options)
    server = ViewerServer(page, host, port)
    out = sys.stdout if out is None else out
    print(f"hivox viewer at {server.url}" + (" (Ctrl-C stops it)" if block else ""), file=out,
          flush=True)
    if open_browser:
        threading.Thread(target=webbrowser.open, args=(server.url,), daemon=True).start()
    if not block:
        return server.start()
    server.serve_forever()
    print("hivox viewer stopped", file=out, flush=True)
    return None
