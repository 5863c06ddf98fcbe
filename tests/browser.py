"""Headless Chromium driven over the DevTools protocol, for tests of the HTML report.

A minimal client: start Chromium with ``--remote-debugging-port=0``, attach to one page, send
commands and collect the events the tests look at (exceptions, console errors, network requests).
Every wait is for an event or a command's answer, with a timeout; nothing sleeps.
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import queue
import re
import shutil
import subprocess
import threading
from pathlib import Path

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
TIMEOUT_S = 120


class BrowserError(RuntimeError):
    pass


class Page:
    def __init__(self, ws, session: str):
        self._ws, self._session = ws, session
        self._ids = itertools.count(1)
        self.events: list[dict] = []

    def _recv(self, timeout: float = TIMEOUT_S) -> dict:
        msg = json.loads(self._ws.recv(timeout=timeout))
        if "id" not in msg:
            self.events.append(msg)
        return msg

    def send(self, method: str, **params):
        i = next(self._ids)
        self._ws.send(json.dumps({"id": i, "method": method, "params": params, "sessionId": self._session}))
        while True:
            msg = self._recv()
            if msg.get("id") == i:
                if "error" in msg:
                    raise BrowserError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def wait_event(self, method: str) -> dict:
        for e in self.events:
            if e.get("method") == method:
                return e
        while True:
            msg = self._recv()
            if msg.get("method") == method:
                return msg

    def eval(self, expr: str):
        """The value of a JavaScript expression (awaited if it is a promise); page exceptions raise."""
        res = self.send("Runtime.evaluate", expression=expr, awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in res:
            raise BrowserError(f"{expr}: {res['exceptionDetails'].get('exception', {}).get('description')}")
        return res["result"].get("value")

    def screenshot(self, selector: str | None = None) -> bytes:
        """A PNG of the whole page, or of one element (scrolled into view first)."""
        params = {"format": "png", "captureBeyondViewport": True}
        if selector:
            box = self.eval(f"(() => {{const e = document.querySelector({json.dumps(selector)}); e.scrollIntoView();"
                            "const r = e.getBoundingClientRect(); return [r.x + scrollX, r.y + scrollY, r.width, r.height];})()")
            params["clip"] = {"x": box[0], "y": box[1], "width": box[2], "height": box[3], "scale": 1}
        return base64.b64decode(self.send("Page.captureScreenshot", **params)["data"])

    def box(self, selector: str) -> tuple[float, float, float, float]:
        """x, y, width, height of an element in the viewport, after scrolling it into view."""
        return tuple(self.eval(f"(() => {{const e = document.querySelector({json.dumps(selector)});"
                               "e.scrollIntoView({block: 'center'}); const r = e.getBoundingClientRect();"
                               "return [r.x, r.y, r.width, r.height];})()"))

    def mouse(self, kind: str, x: float, y: float, buttons: int = 0) -> None:
        """A real input event: kind is mouseMoved, mousePressed or mouseReleased (left button)."""
        extra = {"button": "left", "clickCount": 1} if kind != "mouseMoved" else {}
        self.send("Input.dispatchMouseEvent", type=kind, x=x, y=y, buttons=buttons, **extra)

    def click(self, selector: str) -> None:
        x, y, w, h = self.box(selector)
        self.mouse("mouseMoved", x + w / 2, y + h / 2)
        self.mouse("mousePressed", x + w / 2, y + h / 2, buttons=1)
        self.mouse("mouseReleased", x + w / 2, y + h / 2)

    def key(self, key: str, code: int) -> None:
        for kind in ("rawKeyDown", "keyUp"):
            self.send("Input.dispatchKeyEvent", type=kind, key=key, code=key, windowsVirtualKeyCode=code)

    def errors(self) -> list[str]:
        """Uncaught exceptions, console errors and warnings, and browser log errors so far."""
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                out.append(f"exception: {d.get('exception', {}).get('description') or d.get('text')}")
            elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "warning", "assert"):
                out.append(f"console.{p['type']}: " + " ".join(str(a.get("value", a.get("description")))
                                                             for a in p.get("args", [])))
            elif m == "Log.entryAdded" and p["entry"]["level"] in ("error", "warning"):
                out.append(f"log {p['entry']['level']}: {p['entry']['text']}")
        return out

    def requests(self) -> list[str]:
        return [e["params"]["request"]["url"] for e in self.events if e.get("method") == "Network.requestWillBeSent"]


class Browser:
    """``with Browser(tmp_path) as b: page = b.open(url)``"""

    def __init__(self, profile: Path):
        if CHROMIUM is None:
            raise BrowserError("chromium is not installed")
        self._stack = contextlib.ExitStack()
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-quic",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--disable-extensions", "--remote-debugging-port=0", "--remote-allow-origins=*",
             f"--user-data-dir={profile}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [lines.put(ln) for ln in self.proc.stderr], daemon=True).start()
        seen = []
        while True:
            try:
                ln = lines.get(timeout=TIMEOUT_S)
            except queue.Empty:
                self.close()
                raise BrowserError("chromium did not print its DevTools address: " + "".join(seen[-20:])) from None
            seen.append(ln)
            m = re.search(r"DevTools listening on (ws://\S+)", ln)
            if m:
                break
        from websockets.sync.client import connect

        self._ws = self._stack.enter_context(connect(m.group(1), max_size=None, open_timeout=TIMEOUT_S))

    def open(self, url: str, width: int = 1400, height: int = 1000) -> Page:
        browser = Page(self._ws, None)
        target = self._browser_call(browser, "Target.createTarget", url="about:blank")["targetId"]
        session = self._browser_call(browser, "Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        page = Page(self._ws, session)
        page._ids = browser._ids  # one id sequence per connection
        for domain in ("Page", "Runtime", "Log", "Network"):
            page.send(f"{domain}.enable")
        page.send("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        page.send("Page.navigate", url=url)
        page.wait_event("Page.loadEventFired")
        return page

    @staticmethod
    def _browser_call(p: Page, method: str, **params):
        i = next(p._ids)
        p._ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = json.loads(p._ws.recv(timeout=TIMEOUT_S))
            if msg.get("id") == i:
                if "error" in msg:
                    raise BrowserError(f"{method}: {msg['error']}")
                return msg["result"]

    def close(self) -> None:
        try:
            self._stack.close()
        except Exception:  # the browser may already have closed the connection
            pass
        self.proc.kill()
        self.proc.wait(timeout=TIMEOUT_S)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
