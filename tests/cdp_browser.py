"""Headless Chromium driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``).

Standard library only: no websocket client, no browser download (it runs the system's
``chromium``). Chromium reads NUL-terminated JSON commands on fd 3 and writes replies and events
on fd 4; a reader thread matches replies to commands by id and keeps console errors and uncaught
exceptions for failure messages.

WebGL in headless Chromium comes from SwiftShader (``--use-angle=swiftshader
--enable-unsafe-swiftshader``), the CPU implementation Chromium ships, so the pictures do not
depend on a GPU.
"""
from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-extensions", "--disable-default-apps", "--mute-audio", "--hide-scrollbars",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--remote-debugging-pipe",
]


def find_chromium() -> str | None:
    """The system Chromium (Debian package ``chromium``), or None."""
    env = os.environ.get("IES_BAKE_CHROMIUM")
    if env:
        return env if Path(env).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def chromium_or_skip(*, module: bool = False) -> str:
    """The system Chromium's path; without one the calling test (``module``: its whole module)
    skips with the reason, except under CI (``.ci/run`` installs Debian's ``chromium``), where a
    missing browser is an error, so that the browser tests cannot pass by skipping."""
    import pytest

    exe = find_chromium()
    if exe is None:
        if os.environ.get("CI"):
            raise RuntimeError("chromium is missing under CI: .ci/run must install it (apt-get install chromium)")
        pytest.skip("no chromium on this machine (Debian: apt-get install chromium)", allow_module_level=module)
    return exe


class CDPError(RuntimeError):
    pass


def _high_fd(fd: int) -> int:
    """Move ``fd`` to a number >= 10 so the redirections 3<&N 4>&M (bash: dash takes one digit) cannot clobber it."""
    new = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
    os.close(fd)
    return new


class Chromium:
    """One headless Chromium with one page (a CDP session) of ``width`` x ``height`` CSS pixels
    at device scale 1, so screenshot pixels are CSS pixels."""

    def __init__(self, executable: str, *, width: int = 960, height: int = 640, timeout: float = 20.0,
                 extra_flags: tuple[str, ...] = ()):
        self.timeout = timeout
        self.width, self.height = width, height
        self._profile = tempfile.mkdtemp(prefix="ies_bake-chromium-")
        self._log = open(Path(self._profile) / "chromium.log", "w+b")
        cmd_r, cmd_w = (_high_fd(fd) for fd in os.pipe())
        out_r, out_w = (_high_fd(fd) for fd in os.pipe())
        args = [executable, *FLAGS, *extra_flags, f"--user-data-dir={self._profile}",
                f"--window-size={width},{height}", "about:blank"]
        self.proc = subprocess.Popen(
            [shutil.which("bash") or "/bin/bash", "-c", f'exec "$0" "$@" 3<&{cmd_r} 4>&{out_w}', *args],
            pass_fds=(cmd_r, out_w), stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log)
        os.close(cmd_r)
        os.close(out_w)
        self._w = os.fdopen(cmd_w, "wb", buffering=0)
        self._r = out_r
        self._next = 0
        self._lock = threading.Lock()
        self._replies: dict[int, dict] = {}
        self._cond = threading.Condition()
        self.console_errors: list[str] = []
        self._reader = threading.Thread(target=self._read_loop, daemon=True)
        self._reader.start()
        try:
            target = self.call("Target.createTarget", url="about:blank")["targetId"]
            self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            for domain in ("Page.enable", "Runtime.enable"):
                self.call(domain, session=True)
            self.call("Emulation.setDeviceMetricsOverride", session=True, width=width, height=height,
                      deviceScaleFactor=1, mobile=False)
        except Exception:
            self.close()
            raise

    # -- protocol ------------------------------------------------------------------------------
    def _read_loop(self):
        buf = b""
        while True:
            try:
                chunk = os.read(self._r, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                with self._cond:
                    self._replies[-1] = {"error": {"message": "chromium closed the pipe"}}
                    self._cond.notify_all()
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                msg = json.loads(raw)
                if "id" in msg:
                    with self._cond:
                        self._replies[msg["id"]] = msg
                        self._cond.notify_all()
                elif msg.get("method") == "Runtime.exceptionThrown":
                    d = msg["params"]["exceptionDetails"]
                    self.console_errors.append(d.get("exception", {}).get("description") or d.get("text", ""))
                elif msg.get("method") == "Runtime.consoleAPICalled" and msg["params"]["type"] in ("error", "warning"):
                    self.console_errors.append(" ".join(str(a.get("value", a.get("description", "")))
                                                        for a in msg["params"]["args"]))

    def call(self, method: str, *, session: bool = False, timeout: float | None = None, **params) -> dict:
        with self._lock:
            self._next += 1
            i = self._next
        msg = {"id": i, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        self._w.write(json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + (timeout or self.timeout)
        with self._cond:
            while i not in self._replies:
                if -1 in self._replies:
                    raise CDPError(f"{method}: chromium exited; log tail:\n{self.log_tail()}")
                left = end - time.monotonic()
                if left <= 0:
                    raise CDPError(f"{method}: no reply in {timeout or self.timeout} s")
                self._cond.wait(left)
            reply = self._replies.pop(i)
        if "error" in reply:
            raise CDPError(f"{method}: {reply['error'].get('message')}")
        return reply.get("result", {})

    # -- page helpers ---------------------------------------------------------------------------
    def navigate(self, url: str) -> None:
        self.call("Page.navigate", session=True, url=url)

    def evaluate(self, expression: str, *, timeout: float | None = None):
        """Evaluate in the page (promises awaited); returns the value as JSON data."""
        r = self.call("Runtime.evaluate", session=True, timeout=timeout, expression=expression,
                      returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            raise CDPError(f"page exception: {d.get('exception', {}).get('description') or d.get('text')}")
        return r.get("result", {}).get("value")

    def wait_status(self, timeout: float | None = None) -> str:
        """Poll ``document.body.dataset.status`` until it is "ready" or starts with "error";
        returns it (or raises after ``timeout`` seconds)."""
        end = time.monotonic() + (timeout or self.timeout)
        status = ""
        while time.monotonic() < end:
            status = self.evaluate("(document.body && document.body.dataset.status) || ''") or ""
            if status == "ready" or status.startswith("error"):
                return status
            time.sleep(0.1)
        raise CDPError(f"page status still {status!r} after {timeout or self.timeout} s; "
                       f"console: {self.console_errors[-5:]}")

    def screenshot(self) -> bytes:
        """PNG bytes of the viewport."""
        r = self.call("Page.captureScreenshot", session=True, format="png")
        return base64.b64decode(r["data"])

    def pixels(self):
        """The viewport as a (height, width, 3) float64 numpy array of sRGB values 0..255 (asserted
        to be the page's size: device scale 1)."""
        import io

        import numpy as np
        from PIL import Image

        img = np.asarray(Image.open(io.BytesIO(self.screenshot())).convert("RGB"), dtype=np.float64)
        assert img.shape == (self.height, self.width, 3), img.shape
        return img

    def load(self, url: str):
        """Navigate to ``url``, require the page's status "ready" (the console's last errors in the
        failure), and return :meth:`pixels`."""
        self.navigate(url)
        status = self.wait_status()
        assert status == "ready", f"{status}; console: {self.console_errors[-5:]}"
        return self.pixels()

    def log_tail(self, n: int = 2000) -> str:
        try:
            self._log.flush()
            return (Path(self._profile) / "chromium.log").read_bytes()[-n:].decode("utf-8", "replace")
        except OSError:
            return ""

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self._w.write(json.dumps({"id": 0, "method": "Browser.close", "params": {}}).encode() + b"\0")
            except OSError:
                pass
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        try:
            self._w.close()
        except OSError:
            pass
        self._reader.join(timeout=5)   # EOF once chromium is gone; never close a fd under a read
        try:
            if not self._reader.is_alive():
                os.close(self._r)
        except OSError:
            pass
        self._log.close()
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
