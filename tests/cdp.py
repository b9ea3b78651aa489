"""A minimal Chrome DevTools Protocol client for the dashboard's browser tests (headless Chromium, no driver), the
dashboard server they talk to, and page geometry: element boxes, which of them overlap, what sticks out of its
container."""

from __future__ import annotations

import base64
import itertools
import os
import json
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
import zlib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

from websockets.sync.client import connect

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run")
# No host name resolves, so nothing but the server on 127.0.0.1 can be reached: the page as it is without a network
OFFLINE_FLAGS = ("--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",)


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    """Headless Chromium with one page, driven over CDP. ``offline``: no host outside 127.0.0.1 can be reached.
    Events the page sends (``Network.enable`` turns on the requests') are kept in ``events``."""

    def __init__(self, executable: str, *, width: int = 1400, height: int = 900, offline: bool = False):
        self.profile = Path(tempfile.mkdtemp(prefix="batlab-chromium-"))
        self.events: list[dict] = []
        flags = (*CHROMIUM_FLAGS, *(OFFLINE_FLAGS if offline else ()))
        self.process = subprocess.Popen(
            [executable, *flags, f"--user-data-dir={self.profile}", "--remote-debugging-port=0",
             f"--window-size={width},{height}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = self.profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not port_file.exists() or not port_file.read_text().strip():
            if time.monotonic() > deadline or self.process.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
        page = next(t for t in targets if t["type"] == "page")
        self.socket = connect(page["webSocketDebuggerUrl"], max_size=64 * 2**20, open_timeout=20)
        self._ids = itertools.count(1)
        self.call("Page.enable")
        self.call("Runtime.enable")

    def call(self, method: str, **params):
        message_id = next(self._ids)
        self.socket.send(json.dumps({"id": message_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.socket.recv(timeout=60))
            if reply.get("id") == message_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def requested_urls(self) -> list[str]:
        """Every URL the page asked for since ``Network.enable`` (data: and blob: URLs left out)."""
        self.evaluate("0")  # reads the events that arrived meanwhile
        urls = [e["params"]["request"]["url"] for e in self.events if e["method"] == "Network.requestWillBeSent"]
        return [u for u in urls if not u.startswith(("data:", "blob:"))]

    def hold_workers(self) -> None:
        """Every worker (and out-of-process frame) the page starts from now on waits, never running: viser's scene
        talks to its server from a worker, so its iframe keeps its box but draws nothing. For a test of the page's
        own layout, which three.js in software GL starved of CPU for 10-20 s on a 2-core machine."""
        self.call("Target.setAutoAttach", autoAttach=True, waitForDebuggerOnStart=True, flatten=True)

    def set_viewport(self, width: int, height: int) -> None:
        """Lay the page out as in a ``width`` x ``height`` window (CSS pixels)."""
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)

    def wait_for(self, expression: str, *, timeout_s: float = 60.0):
        """The value of ``expression`` once it is truthy; AssertionError when it never is."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(f"never true in the page: {expression}")
            time.sleep(0.3)

    def navigate(self, url: str, *, settle_s: float = 3.0) -> None:
        self.call("Page.navigate", url=url)
        deadline = time.monotonic() + 30
        while self.evaluate("document.readyState") != "complete" and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(settle_s)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return result.get("result", {}).get("value")

    def click(self, x: float, y: float) -> None:
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)
            time.sleep(0.05)

    def set_files(self, selector: str, paths: list[str]) -> None:
        """Choose ``paths`` in the file input ``selector``, as a user picking files would."""
        root = self.call("DOM.getDocument")["root"]["nodeId"]
        node = self.call("DOM.querySelector", nodeId=root, selector=selector)["nodeId"]
        self.call("DOM.setFileInputFiles", nodeId=node, files=paths)

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        try:
            self.socket.close()
        finally:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
            shutil.rmtree(self.profile, ignore_errors=True)


class Box(NamedTuple):
    """An element's border box in CSS pixels, as ``getBoundingClientRect`` gives it."""

    left: float
    top: float
    right: float
    bottom: float
    text: str = ""


_BOX_JS = """(e) => { const r = e.getBoundingClientRect();
    return [r.left, r.top, r.right, r.bottom, (e.textContent || e.id || e.tagName).trim().slice(0, 60)]; }"""


def element_boxes(browser: Browser, selectors: Sequence[str]) -> dict[str, Box]:
    """The box of every visible element each selector matches, named ``selector`` (the first) or ``selector[i]``;
    elements not drawn (display: none, zero size) are left out."""
    found = browser.evaluate(f"""(() => {{ const box = {_BOX_JS};
        return {json.dumps(list(selectors))}.map((s) => [...document.querySelectorAll(s)].map(box)); }})()""")
    boxes = {}
    for selector, matches in zip(selectors, found, strict=True):
        drawn = [Box(*m) for m in matches if m[2] > m[0] and m[3] > m[1]]
        for i, box in enumerate(drawn):
            boxes[selector if i == 0 else f"{selector}[{i}]"] = box
    return boxes


def overlaps(boxes: Mapping[str, Box], *, tolerance_px: float = 0.5) -> list[tuple[str, str]]:
    """The pairs of named boxes that share more than ``tolerance_px`` in both directions."""
    named = list(boxes.items())
    return [(a, b) for i, (a, first) in enumerate(named) for b, second in named[i + 1:]
            if min(first.right, second.right) - max(first.left, second.left) > tolerance_px
            and min(first.bottom, second.bottom) - max(first.top, second.top) > tolerance_px]


def sticking_out(browser: Browser, container: str, inner: str, *, tolerance_px: float = 1.0,
                 horizontally_only: bool = False) -> list[str]:
    """Each drawn ``inner`` element (a CSS selector within each ``container`` match) whose box leaves its
    container's box: a clipped chart label, a button cut off by its card. ``horizontally_only``: for a container
    that scrolls vertically. Described as text for the assertion."""
    return browser.evaluate(f"""(() => {{ const box = {_BOX_JS}, out = [];
        for (const c of document.querySelectorAll({json.dumps(container)})) {{
            const [l, t, r, b] = box(c);
            for (const e of c.querySelectorAll({json.dumps(inner)})) {{
                const [el, et, er, eb, text] = box(e);
                if (er <= el || eb <= et) continue;
                const across = el < l - {tolerance_px} || er > r + {tolerance_px};
                const down = {json.dumps(not horizontally_only)} && (et < t - {tolerance_px} || eb > b + {tolerance_px});
                if (across || down)
                    out.push(`${{c.id || c.className}}: "${{text}}" at [${{[el, et, er, eb].map(Math.round)}}] ` +
                             `outside [${{[l, t, r, b].map(Math.round)}}]`);
            }}
        }}
        return out; }})()""")


def _get_json(url: str):
    return json.loads(urllib.request.urlopen(url, timeout=10).read())


@contextmanager
def serving(data_dir: Path, *, timeout_s: float = 90.0,
            env: Mapping[str, str] | None = None) -> Iterator[tuple[str, str | None]]:
    """``batlab serve`` on free ports over ``data_dir``, as a user starts it (``env``: settings as environment
    variables, e.g. ``BATLAB_MAX_STEPS``): yields (the API's base URL, the viser scene's URL), then stops it."""
    from tests.test_dashboard_scene import free_port

    api, viser_port = free_port(), free_port()
    process = subprocess.Popen(
        [sys.executable, "-c", "from app.cli import app; app()", "serve", "--port", str(api), "--viser-port",
         str(viser_port), "--data-dir", str(data_dir)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        env={**os.environ, **(env or {})})
    base = f"http://127.0.0.1:{api}"
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            try:
                config = _get_json(f"{base}/api/config")
                break
            except OSError:
                if process.poll() is not None or time.monotonic() > deadline:
                    output = process.stdout.read().decode() if process.poll() is not None else ""
                    raise RuntimeError(f"batlab serve did not come up: {output}") from None
                time.sleep(0.3)
        yield base, config["viser_url"]
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()


def png_colours(png: bytes) -> int:
    """Distinct RGB colours of a PNG screenshot (8-bit RGB or RGBA, as Chromium writes), sampled every 7th pixel."""
    assert png[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    position, idat, width = 8, b"", 0
    while position < len(png):
        length, kind = struct.unpack(">I4s", png[position:position + 8])
        data = png[position + 8:position + 8 + length]
        if kind == b"IHDR":
            width, height, _depth, colour_type = struct.unpack(">IIBB", data[:10])
            channels = {2: 3, 6: 4}[colour_type]
        elif kind == b"IDAT":
            idat += data
        position += 12 + length
    raw = zlib.decompress(idat)
    stride = width * channels
    colours, previous = set(), bytearray(stride)
    for row in range(height):
        start = row * (stride + 1)
        filter_type, line = raw[start], bytearray(raw[start + 1:start + 1 + stride])
        for i in range(stride):  # undo the PNG row filters
            left = line[i - channels] if i >= channels else 0
            up = previous[i]
            upper_left = previous[i - channels] if i >= channels else 0
            if filter_type == 1:
                line[i] = (line[i] + left) & 255
            elif filter_type == 2:
                line[i] = (line[i] + up) & 255
            elif filter_type == 3:
                line[i] = (line[i] + (left + up) // 2) & 255
            elif filter_type == 4:
                p = left + up - upper_left
                pa, pb, pc = abs(p - left), abs(p - up), abs(p - upper_left)
                line[i] = (line[i] + (left if pa <= pb and pa <= pc else up if pb <= pc else upper_left)) & 255
        if row % 7 == 0:
            for x in range(0, width, 7):
                colours.add(bytes(line[x * channels:x * channels + 3]))
        previous = line
    return len(colours)
