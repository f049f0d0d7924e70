"""Browser-level check of the served web viewer: `replay(..., mode="serve")` on localhost,
loaded in headless Chromium through the DevTools protocol (stdlib WebSocket client).

Asserts the page is the Rerun viewer, that it connected to our gRPC server, and that it
rendered our data: the screenshot's 2D-view half contains the plant rod's colour and the
actuated links' colour, which only arrive over the gRPC connection. Only localhost traffic.

Also usable as a script to screenshot any URL (docs/replay.png):
    python tests/test_viewer_browser.py URL OUT.png [--wait S] [--size 1600x900]
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--remote-debugging-address=127.0.0.1",
    "--remote-debugging-port=0",
]


class DevTools:
    """Minimal Chrome DevTools Protocol client over a stdlib WebSocket (RFC 6455), localhost only."""

    def __init__(self, ws_url: str, timeout: float = 60.0):
        if not ws_url.startswith(("ws://127.0.0.1:", "ws://localhost:")):
            raise ValueError(f"refusing non-local DevTools URL {ws_url}")
        hostport, path = ws_url[len("ws://"):].split("/", 1)
        host, port = hostport.rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("DevTools closed during the WebSocket handshake")
            buf += chunk
        head, self._buf = buf.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"DevTools WebSocket handshake failed: {head[:80]!r}")
        self._id = 0

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("DevTools connection closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _send_text(self, text: str) -> None:
        data = text.encode()
        n = len(data)
        head = bytes([0x81])  # FIN + text frame; client frames are masked
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        masked = (np.frombuffer(data, np.uint8) ^ np.resize(np.frombuffer(mask, np.uint8), n)).tobytes()
        self.sock.sendall(head + mask + masked)

    def _recv_message(self) -> dict:
        message = b""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            payload = self._read(n)
            opcode = b0 & 0x0F
            if opcode == 0x8:
                raise ConnectionError("DevTools closed the WebSocket")
            if opcode in (0x0, 0x1, 0x2):
                message += payload
                if b0 & 0x80:
                    return json.loads(message)

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self._send_text(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = self._recv_message()
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        self.sock.close()


class HeadlessChromium:
    """Chromium with a fresh profile; yields a DevTools client on its first page."""

    def __init__(self, size: tuple[int, int] = (1600, 900)):
        if CHROMIUM is None:
            raise FileNotFoundError("chromium not installed")
        self.profile = tempfile.mkdtemp(prefix="rodrun-chromium-")
        flags = CHROMIUM_FLAGS + [f"--user-data-dir={self.profile}", f"--window-size={size[0]},{size[1]}"]
        self.proc = subprocess.Popen(
            [CHROMIUM, *flags, "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        port_file = Path(self.profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.exists() and port_file.read_text().strip()):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as resp:
            pages = json.load(resp)
        self.devtools = DevTools(next(p for p in pages if p["type"] == "page")["webSocketDebuggerUrl"])
        self.devtools.call("Page.enable")

    def close(self) -> None:
        if getattr(self, "devtools", None) is not None:
            self.devtools.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        shutil.rmtree(self.profile, ignore_errors=True)


def colour_pixels(png: bytes, rgb: tuple[int, int, int], box=(0.0, 0.0, 1.0, 1.0), tol: int = 18) -> int:
    """Number of pixels within ``tol`` of ``rgb`` inside the fractional box (x0, y0, x1, y1)."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = img.shape
    x0, y0, x1, y1 = box
    region = img[int(y0 * h): int(y1 * h), int(x0 * w): int(x1 * w)]
    return int(np.all(np.abs(region - np.array(rgb)) <= tol, axis=-1).sum())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as resp:
                if resp.status == 200:
                    return
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"{url} did not answer within {timeout} s")
        time.sleep(0.2)


SERVE_SCRIPT = """
import sys
from rodrun import viz
viz.replay(sys.argv[1], mode="serve", web_port=int(sys.argv[2]), grpc_port=int(sys.argv[3]))
"""


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_served_web_viewer_loads_connects_and_renders(tmp_path):
    sys.path.insert(0, str(Path(__file__).parent))
    from test_viz import synthetic_run, write_mcap

    from rodrun import viz

    info, end, ch = synthetic_run(duration=0.3, dt=2e-3)
    mcap = write_mcap(tmp_path / "run.mcap", info, end, ch)
    web, grpc = free_port(), free_port()
    server = subprocess.Popen(
        [sys.executable, "-c", SERVE_SCRIPT, str(mcap), str(web), str(grpc)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    browser = None
    try:
        wait_http(f"http://127.0.0.1:{web}/", timeout=30)
        browser = HeadlessChromium()
        dt = browser.devtools
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
        dt.call("Page.navigate", url=url)
        # the wasm viewer compiles, connects over gRPC and draws with the software rasterizer:
        # poll (bounded) until the rod and the actuated links are on screen
        left = (0.0, 0.05, 0.58, 0.95)  # the 2D view (blueprint column share 3:2)
        deadline = time.monotonic() + 120
        rod = actuated = sensors = 0
        while time.monotonic() < deadline:
            time.sleep(2.0)
            png = dt.screenshot()
            # the estimate (drawn on top) nearly hides the plant: count the rod as either colour
            rod = colour_pixels(png, viz.PLANT_COLOR, left) + colour_pixels(png, viz.ESTIMATE_COLOR, left)
            actuated = colour_pixels(png, viz.ACTUATED_COLOR, left)
            sensors = colour_pixels(png, viz.SENSOR_COLOR, left)
            if rod > 400 and actuated > 100 and sensors > 20:
                break
        (tmp_path / "viewer.png").write_bytes(png)
        assert dt.evaluate("document.title") == "Rerun Viewer"
        assert dt.evaluate("document.querySelectorAll('canvas').length") >= 1
        assert rod > 400, f"rod (plant/estimate colours) not rendered ({rod} px)"
        assert actuated > 100, f"actuated links not rendered ({actuated} px)"
        assert sensors > 20, f"sensed nodes not rendered ({sensors} px)"
    finally:
        if browser is not None:
            browser.close()
        server.terminate()
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(10)


def main(argv: list[str]) -> int:
    """Screenshot URL into OUT.png after --wait seconds (default 40)."""
    import argparse

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--wait", type=float, default=40.0)
    ap.add_argument("--size", default="1600x900")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))
    browser = HeadlessChromium((w, h))
    try:
        browser.devtools.call("Page.navigate", url=args.url)
        time.sleep(args.wait)
        Path(args.out).write_bytes(browser.devtools.screenshot())
    finally:
        browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
