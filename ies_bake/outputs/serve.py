"""``ies-bake view``: serve a bake folder (its index.html viewer, :mod:`.viewer`) on 127.0.0.1.
Kept apart from the viewer's writing so that a bake never imports http.server, socket or
webbrowser."""
from __future__ import annotations

import functools
import os
import socket
import sys
import threading
import webbrowser
from http import HTTPStatus
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from ..errors import BakeError, IesBakeError
from .viewer import MIME_TYPES



class ViewerHandler(SimpleHTTPRequestHandler):
    """GET/HEAD of files inside one folder: no listings, nothing outside it (symlinks included),
    JavaScript as text/javascript, no caching (a re-bake shows on reload), quiet logs."""

    extensions_map = {**SimpleHTTPRequestHandler.extensions_map, **MIME_TYPES}
    server_version = "ies_bake-view"
    sys_version = ""

    def send_head(self):
        path = os.path.realpath(self.translate_path(self.path))
        root = os.path.realpath(self.directory)
        if path != root and not path.startswith(root + os.sep):
            self.send_error(HTTPStatus.NOT_FOUND, "outside the served folder")
            return None
        return super().send_head()

    def list_directory(self, path):
        self.send_error(HTTPStatus.NOT_FOUND, "no directory listings")
        return None

    def end_headers(self):
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        super().end_headers()

    def log_message(self, format, *args):
        pass

    def log_request(self, code="-", size="-"):
        if str(code).isdigit() and int(code) >= 400:
            sys.stderr.write(f"ies-bake view: {int(code)} {self.requestline}\n")


class ViewerServer(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request, client_address):
        exc = sys.exc_info()[1]
        if isinstance(exc, (ConnectionError, TimeoutError, socket.timeout)):
            return   # the browser went away mid-response: nothing to report
        sys.stderr.write(f"ies-bake view: error serving {client_address[0]}: {exc!r}\n")


def make_server(out_dir, port: int) -> tuple[ViewerServer, str]:
    root = Path(out_dir)
    if not root.is_dir():
        raise BakeError(root, None, "not a folder")
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise BakeError(None, "--port", f"must be 0..65535, got {port!r}")
    handler = functools.partial(ViewerHandler, directory=str(root.resolve()))
    try:
        server = ViewerServer(("127.0.0.1", port), handler)
    except OSError as e:
        raise BakeError(None, "--port", f"cannot listen on 127.0.0.1:{port}: {e.strerror or e}") from None
    return server, f"http://127.0.0.1:{server.server_address[1]}/"


def start_server(out_dir, *, port: int = 0):
    """Serve ``out_dir`` on 127.0.0.1 (``port`` 0 = any free port) from a background thread.
    Returns ``(url, stop)``; ``stop()`` shuts the server down and closes its socket."""
    server, url = make_server(out_dir, port)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                              name="ies_bake-view", daemon=True)
    thread.start()
    stopped = threading.Event()

    def stop():
        if not stopped.is_set():
            stopped.set()
            server.shutdown()
            server.server_close()
            thread.join(timeout=5)

    return url, stop


def serve(out_dir, *, port: int = 0, open_browser: bool = True) -> None:
    """Serve ``out_dir`` on 127.0.0.1:``port`` (0 = any free port), print the URL, open it in the
    default browser unless ``open_browser`` is False, and run until Ctrl-C (then return)."""
    server, url = make_server(out_dir, port)
    try:
        print(f"ies-bake view: serving {Path(out_dir)} at {url} (Ctrl-C to stop)", flush=True)
        if open_browser:
            try:
                webbrowser.open(url)
            except webbrowser.Error:
                pass   # no browser here: the URL is printed
        server.serve_forever(poll_interval=0.25)
    except KeyboardInterrupt:
        print("ies-bake view: stopped", flush=True)
    finally:
        server.server_close()


def view_main(out_dir, port: int = 0, no_browser: bool = False) -> int:
    """``ies-bake view OUT [--port P] [--no-browser]``: 0 after Ctrl-C, 2 with one line on stderr
    when OUT is not a folder, has no index.html, or the port cannot be used."""
    out = Path(out_dir)
    try:
        if not out.is_dir():
            raise BakeError(out, None, "not a folder")
        if not (out / "index.html").is_file():
            raise BakeError(out, None, "no index.html here; bake into this folder first "
                                       "(ies-bake bake SCENE -o OUT writes the viewer)")
        serve(out, port=port, open_browser=not no_browser)
    except IesBakeError as e:
        print(f"ies-bake: error: {e}", file=sys.stderr)
        return 2
    return 0
