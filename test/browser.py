"""A real browser for the tests: Debian's chromium, headless, rendering WebGL in software
(swiftshader), driven over the DevTools protocol so that one page can be screenshotted
several times while it runs (docs/testing.md, "The live view in a browser").

A missing browser is a failure with what to install, never a skip: ``scripts/test.sh``
installs it where it runs as root (CI).
"""

from __future__ import annotations

import base64
import collections
import io
import itertools
import json
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np

CANDIDATES = ("chromium", "chromium-browser", "google-chrome")
INSTALL_HINT = ("install Debian's chromium (apt-get install chromium; scripts/test.sh does "
                "this itself when it runs as root)")

#: Headless with software WebGL (swiftshader), no network of its own, a fresh profile.
FLAGS = ("--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         "--no-default-browser-check", "--disable-gpu-sandbox", "--mute-audio")


def find_chromium() -> str | None:
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    """One headless chromium with one page, over the DevTools protocol."""

    def __init__(self, profile: Path, width: int = 1000, height: int = 700,
                 timeout: float = 120.0) -> None:
        from websockets.sync.client import connect

        exe = find_chromium()
        if exe is None:
            raise FileNotFoundError(f"no chromium on PATH ({', '.join(CANDIDATES)}): "
                                    f"{INSTALL_HINT}")
        profile.mkdir(parents=True, exist_ok=True)
        self.log = (profile / "chromium.log").open("w")
        self.proc = subprocess.Popen(
            [exe, *FLAGS, f"--window-size={width},{height}", f"--user-data-dir={profile}",
             "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
             "about:blank"], stdout=self.log, stderr=subprocess.STDOUT)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while not (port_file.is_file() and port_file.read_text().strip()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise RuntimeError(f"chromium did not start (exit {self.proc.poll()}): "
                                   f"{(profile / 'chromium.log').read_text()[-2000:]}")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        self.ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None,
                          open_timeout=timeout)
        self._ids = itertools.count(1)
        self._events: collections.deque = collections.deque(maxlen=200)
        self.width, self.height = width, height

    def call(self, method: str, timeout: float = 180.0, **params) -> dict:
        """One DevTools command; its result (events on the way are passed over)."""
        ident = next(self._ids)
        self.ws.send(json.dumps({"id": ident, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{method}: no answer within {timeout:g} s")
            reply = json.loads(self.ws.recv(timeout=left))
            if "method" in reply:  # an event on the way: kept for wait_for_event
                self._events.append(reply)
                continue
            if reply.get("id") == ident:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def open(self, url: str, hidden: tuple[str, ...] = ()) -> None:
        """Navigate to ``url`` at one CSS pixel per device pixel; elements matching the
        CSS selectors ``hidden`` are never shown (a style installed before the page's own
        scripts run, so there is no moment at which they could be screenshotted)."""
        self.call("Page.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=self.width,
                  height=self.height, deviceScaleFactor=1, mobile=False)
        if hidden:
            rule = json.dumps(", ".join(hidden) + " { display: none !important; }")
            self.call("Page.addScriptToEvaluateOnNewDocument", source=(
                "document.addEventListener('DOMContentLoaded', () => {"
                " const s = document.createElement('style');"
                f" s.textContent = {rule}; document.head.appendChild(s); }});"))
        self.call("Page.navigate", url=url)
        # a navigation to another site may swap the page's renderer: until the new
        # document has loaded, a screenshot answers "Not attached to an active page"
        self.wait_for_event("Page.loadEventFired", timeout=600.0)

    def wait_for_event(self, name: str, timeout: float) -> dict:
        """The parameters of the next DevTools event ``name`` (others passed over)."""
        for message in list(self._events):
            if message.get("method") == name:
                self._events.remove(message)
                return message.get("params", {})
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {name} within {timeout:g} s")
            message = json.loads(self.ws.recv(timeout=left))
            if message.get("method") == name:
                return message.get("params", {})

    def screenshot(self, timeout: float = 180.0) -> tuple[np.ndarray, bytes]:
        """The page as an (H, W, 3) uint8 array, and the PNG it came from (a software
        renderer on a loaded machine may take minutes to its next frame: ``timeout``)."""
        from PIL import Image

        png = base64.b64decode(self.call("Page.captureScreenshot", timeout=timeout,
                                         format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")), png

    def close(self) -> None:
        ws = getattr(self, "ws", None)
        if ws is not None:
            ws.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def colour_mask(image: np.ndarray, rgb: tuple[int, int, int], tolerance: int = 40
                ) -> np.ndarray:
    """Pixels within ``tolerance`` (per channel) of ``rgb``."""
    return np.all(np.abs(image.astype(int) - np.array(rgb)) <= tolerance, axis=-1)


def orange_mask(image: np.ndarray) -> np.ndarray:
    """Orange pixels, whatever the shading: red high, green between, blue low.  The
    backbone's (255, 110, 0) is drawn as (242, 132, 28) in one session and (244, 155,
    71) in another (three.js' colour management, the page's fade while it connects);
    the scene's other colours (red and yellow axes, blue, green, purple, grey) are not
    orange."""
    r, g, b = (image[..., k].astype(int) for k in range(3))
    return (r >= 200) & (g >= 90) & (g <= 175) & (b <= 90) & (r - g >= 50)


#: viser's notices (it tells a software-WebGL browser so, with an orange stripe over the
#: scene): hidden from the first frame with ``Browser.open(url, hidden=NOTICES)``, as a
#: person would close them.
NOTICES = (".mantine-Notifications-root",)


def lowest_columns(mask: np.ndarray, rows: int = 8) -> float:
    """The mean column of the mask's pixels in its ``rows`` lowest rows that have any:
    where the lower end of a hanging line is drawn."""
    ys = np.flatnonzero(mask.any(axis=1))
    if len(ys) == 0:
        return float("nan")
    return float(np.nonzero(mask[ys[-rows:]])[1].mean())
