"""A small headless-Chromium driver over the DevTools protocol (for page tests).

Chromium is started with ``--remote-debugging-pipe``: it reads protocol messages from its
fd 3 and writes them to its fd 4, each a JSON text ended by a NUL byte. That needs no
websocket library and no port. One page target is attached in flat mode; ``send`` runs a
command on it and waits for the answer, ``evaluate`` runs JavaScript and returns its value.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         "--disable-extensions", "--disable-default-apps", "--mute-audio",
         "--remote-debugging-pipe"]


def find_chromium() -> str | None:
    """The Chromium (or Chrome) executable on PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class BrowserError(RuntimeError):
    pass


class Browser:
    """Headless Chromium with one page, driven over the DevTools pipe.

    Use as a context manager; ``timeout_s`` bounds every wait for an answer.
    """

    def __init__(self, executable: str | None = None, *, width: int = 1200,
                 height: int = 800, timeout_s: float = 20.0):
        exe = executable or find_chromium()
        if exe is None:
            raise BrowserError("no chromium on PATH")
        self.timeout_s = timeout_s
        self._profile = tempfile.mkdtemp(prefix="pv-chromium-")
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()

        def child_fds():               # the pipe ends become the child's fds 3 and 4
            r, w = os.dup(to_child_r), os.dup(from_child_w)  # copies: dup2(r, 3) spares w
            os.dup2(r, 3)
            os.dup2(w, 4)

        self.proc = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={self._profile}",
             f"--window-size={width},{height}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=child_fds, close_fds=False)   # (Python's own fds are not inherited)
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []
        self.session = None
        try:
            targets = self.send("Target.getTargets")["targetInfos"]
            page = next(t for t in targets if t["type"] == "page")
            self.session = self.send("Target.attachToTarget", targetId=page["targetId"],
                                     flatten=True, session=False)["sessionId"]
            self.send("Page.enable")
            self.send("Runtime.enable")
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------ protocol
    def _read_message(self, deadline) -> dict:
        while b"\0" not in self._buf:
            if time.monotonic() > deadline:
                raise BrowserError("no answer from chromium in time")
            if self.proc.poll() is not None:
                raise BrowserError(f"chromium exited with code {self.proc.returncode}")
            import select

            ready, _, _ = select.select([self._from_child], [], [], 0.2)
            if ready:
                chunk = os.read(self._from_child, 1 << 20)
                if not chunk:
                    raise BrowserError("chromium closed the pipe")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def send(self, method: str, session: bool = True, **params):
        """Run a protocol command (on the page's session unless ``session=False``) and
        return its result; :class:`BrowserError` on a protocol error."""
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session and self.session is not None:
            msg["sessionId"] = self.session
        data = json.dumps(msg).encode() + b"\0"
        while data:
            data = data[os.write(self._to_child, data):]
        deadline = time.monotonic() + self.timeout_s
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def evaluate(self, expression: str):
        """The value of a JavaScript expression (awaited if a promise)."""
        r = self.send("Runtime.evaluate", expression=expression, returnByValue=True,
                      awaitPromise=True)
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            text = d.get("exception", {}).get("description") or d.get("text")
            raise BrowserError(f"JavaScript error: {text}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float | None = None):
        """Poll a JavaScript expression until it is truthy; returns its value."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            v = self.evaluate(expression)
            if v:
                return v
            if time.monotonic() > deadline:
                raise BrowserError(f"timed out waiting for {expression}")
            time.sleep(0.05)

    # ------------------------------------------------------------ page
    def open(self, url: str) -> None:
        self.send("Page.navigate", url=url)
        self.wait_for("document.readyState === 'complete'")

    def viewport(self, width: int, height: int, scale: float = 1.0) -> None:
        """Emulate a window of ``width`` x ``height`` CSS px at ``devicePixelRatio`` scale."""
        self.send("Emulation.setDeviceMetricsOverride", width=width, height=height,
                  deviceScaleFactor=scale, mobile=False)

    def mouse(self, kind: str, x: float, y: float, button: str = "left",
              buttons: int | None = None) -> None:
        """One mouse event at viewport CSS px ``(x, y)``: kind pressed, moved, released."""
        if buttons is None:
            buttons = 1 if (kind == "pressed" or (kind == "moved" and button != "none")) else 0
        self.send("Input.dispatchMouseEvent", type=f"mouse{kind.capitalize()}", x=x, y=y,
                  button=button, buttons=buttons, clickCount=1)

    def click(self, x: float, y: float) -> None:
        self.mouse("moved", x, y, button="none", buttons=0)
        self.mouse("pressed", x, y)
        self.mouse("released", x, y)

    def drag(self, x0, y0, x1, y1, steps: int = 4) -> None:
        self.mouse("moved", x0, y0, button="none", buttons=0)
        self.mouse("pressed", x0, y0)
        for k in range(1, steps + 1):
            t = k / steps
            self.mouse("moved", x0 + t * (x1 - x0), y0 + t * (y1 - y0))
        self.mouse("released", x1, y1)

    def screenshot(self, path, clip=None) -> None:
        """A PNG of the viewport (device px), or of ``clip = (x, y, width, height)`` CSS px."""
        import base64

        extra = {} if clip is None else {"clip": dict(zip(("x", "y", "width", "height"), clip),
                                                       scale=1)}
        data = self.send("Page.captureScreenshot", format="png", **extra)["data"]
        with open(path, "wb") as f:
            f.write(base64.b64decode(data))

    # ------------------------------------------------------------ end
    def close(self) -> None:
        if getattr(self, "proc", None) is not None and self.proc.poll() is None:
            try:
                self.send("Browser.close", session=False)
                self.proc.wait(timeout=5)
            except (BrowserError, OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=5)
        for fd in (getattr(self, "_to_child", None), getattr(self, "_from_child", None)):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._to_child = self._from_child = None
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
