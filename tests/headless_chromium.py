"""A headless Chromium driven over the DevTools protocol, for the viewer's end-to-end test.

`chromium --screenshot` takes one picture after a fixed virtual-time budget; on a loaded machine the
scene (which arrives over viser's websocket, in real time) may not be drawn yet, and the test then
fails on a blank page. Driving the browser lets the test look again until the page is drawn or a
real deadline passes, so it waits as long as the machine needs and no longer.
"""

from __future__ import annotations

import base64
import itertools
import json
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np
from websockets.sync.client import connect


class HeadlessChromium:
    """One headless Chromium showing `url` in its single page, closed (with its profile) on exit."""

    def __init__(self, executable: str, url: str, window: tuple[int, int] = (1280, 800)) -> None:
        self._profile = tempfile.TemporaryDirectory(prefix="ecd-chromium-")
        profile = Path(self._profile.name)
        self._log = (profile / "chromium.log").open("w")
        self._process = subprocess.Popen(
            [executable, "--headless", "--no-sandbox", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", f"--window-size={window[0]},{window[1]}",
             "--remote-debugging-port=0", "--remote-allow-origins=*",
             f"--user-data-dir={profile}", url],
            stdout=subprocess.DEVNULL, stderr=self._log,
        )  # fmt: skip
        self._ids = itertools.count(1)
        try:
            self._page = connect(self._page_socket(profile, timeout_s=60.0), max_size=None)
        except BaseException:
            self.close()
            raise

    def _page_socket(self, profile: Path, timeout_s: float) -> str:
        # Chromium writes the port it chose to DevToolsActivePort once DevTools listens.
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                raise RuntimeError(f"chromium exited ({self._process.returncode}); see its log")
            lines = port_file.read_text().split() if port_file.exists() else []
            if lines:
                with urllib.request.urlopen(f"http://127.0.0.1:{lines[0]}/json/list") as reply:
                    pages = [t for t in json.load(reply) if t["type"] == "page"]
                if pages:
                    return pages[0]["webSocketDebuggerUrl"]
            time.sleep(0.2)
        raise TimeoutError(f"chromium's DevTools did not answer within {timeout_s:.0f} s")

    def command(self, method: str, **params: object) -> dict:
        """Send one DevTools command and return its result (events in between are skipped)."""
        sent = next(self._ids)
        self._page.send(json.dumps({"id": sent, "method": method, "params": params}))
        while True:
            message = json.loads(self._page.recv(timeout=60.0))
            if message.get("id") == sent:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message["result"]

    def screenshot(self) -> np.ndarray:
        png = base64.b64decode(self.command("Page.captureScreenshot", format="png")["data"])
        return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)

    def screenshot_until(
        self, ready: Callable[[np.ndarray], bool], timeout_s: float, every_s: float = 2.0
    ) -> np.ndarray:
        """Screenshots until `ready` holds or `timeout_s` passes; returns the last one taken.

        While the page is still loading DevTools may refuse a screenshot; that counts as not ready.
        """
        deadline = time.monotonic() + timeout_s
        image, refusal = None, None
        while time.monotonic() < deadline:
            try:
                image = self.screenshot()
            except RuntimeError as error:
                refusal = error
            else:
                if ready(image):
                    break
            time.sleep(every_s)
        if image is None:
            raise TimeoutError(f"no screenshot within {timeout_s:.0f} s: {refusal}")
        return image

    def close(self) -> None:
        if hasattr(self, "_page"):
            self._page.close()
        self._process.terminate()
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._log.close()
        self._profile.cleanup()

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
