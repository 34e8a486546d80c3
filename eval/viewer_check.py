"""A repeatable look at a recording as a person sees it: serve it with rerun's web viewer, open it in
headless Chromium, wait for the viewer to draw, save a screenshot.

    python -m eval.viewer_check RECORDING.rrd --out shot.png [--wait 40] [--size 1600x1000]

Needs Chromium (``chromium``, ``chromium-browser`` or ``google-chrome`` on PATH; on Debian
``apt-get install chromium``) and the DevTools protocol's websocket client
(``pip install -e .[viewer]``). WebGL runs in software (SwiftShader), so the first frames take a
while: ``--wait`` seconds after the page loads.
"""

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from eval.cli import UsageError, run_cli
from tkheur.core.files import absolute, atomic_write_bytes

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_browser():
    """The first Chromium on PATH, or None."""
    return next((shutil.which(b) for b in BROWSERS if shutil.which(b)), None)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout: float) -> str:
    deadline = time.time() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                return r.read().decode()
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.3)


def screenshot(browser: str, url: str, out: Path, size=(1600, 1000), wait_s: float = 40.0) -> None:
    """Open ``url`` in headless ``browser``, wait ``wait_s`` seconds, write a PNG to ``out``."""
    import websocket

    port = free_port()
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.Popen(
            start_new_session=True,
            args=[
                browser,
                "--headless=new",
                "--no-sandbox",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                f"--remote-debugging-port={port}",
                f"--remote-allow-origins=http://127.0.0.1:{port}",  # Chromium 111+ checks the client's Origin
                f"--user-data-dir={profile}",
                f"--window-size={size[0]},{size[1]}",
                "--hide-scrollbars",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            pages = json.loads(_wait_http(f"http://127.0.0.1:{port}/json", 30))
            page = next(p for p in pages if p.get("type") == "page")
            # no Origin header at all: current Chromium rejects a DevTools client whose origin it was not told of
            ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=120, suppress_origin=True)
            ids = iter(range(1, 1_000_000))

            def call(method, **params):
                i = next(ids)
                ws.send(json.dumps({"id": i, "method": method, "params": params}))
                while True:
                    msg = json.loads(ws.recv())
                    if msg.get("id") == i:
                        if "error" in msg:
                            raise RuntimeError(f"{method}: {msg['error']}")
                        return msg.get("result", {})

            call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1, mobile=False)
            call("Page.navigate", url=url)
            time.sleep(wait_s)
            png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
            ws.close()
        finally:
            _stop_group(proc)
    atomic_write_bytes(out, png)


def _stop_group(proc: subprocess.Popen) -> None:
    """Stop ``proc`` and every process it started (its process group): SIGTERM, then SIGKILL."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            continue


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m eval.viewer_check", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("recording", help="a .rrd file (python -m eval ... --save FILE, or a training run's train.rrd)")
    p.add_argument("--out", default="viewer.png", help="the screenshot, PNG (default viewer.png)")
    p.add_argument(
        "--wait", type=float, default=40.0, help="seconds to let the viewer draw after the page loads (default 40)"
    )
    p.add_argument("--size", default="1600x1000", help="window WIDTHxHEIGHT (default 1600x1000)")
    args = p.parse_args(argv)
    rrd = Path(absolute(args.recording))
    if not rrd.is_file():
        raise UsageError(f"{args.recording}: no such recording")
    try:
        size = tuple(int(v) for v in args.size.lower().split("x"))
        assert len(size) == 2 and min(size) > 0
    except (ValueError, AssertionError):
        raise UsageError(f"--size: expected WIDTHxHEIGHT, got {args.size!r}") from None
    if not args.wait >= 0:
        raise UsageError(f"--wait: must be >= 0 seconds, got {args.wait}")
    browser = find_browser()
    if browser is None:
        raise UsageError(
            "chromium: not found on PATH (" + ", ".join(BROWSERS) + "); install it, e.g. apt-get install chromium"
        )
    try:
        import websocket  # noqa: F401
    except ImportError:
        raise UsageError("websocket-client: not installed; pip install -e .[viewer]") from None
    rerun = shutil.which("rerun")
    if rerun is None:
        raise UsageError("rerun: the rerun-sdk command is not on PATH")
    web, grpc = free_port(), free_port()
    # its own process group: the rerun command starts the viewer binary as a child, and both must go
    server = subprocess.Popen(
        [rerun, "--serve-web", "--web-viewer-port", str(web), "--port", str(grpc), str(rrd)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        _wait_http(f"http://127.0.0.1:{web}/", 30)
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        out = Path(absolute(args.out))
        screenshot(browser, url, out, size, args.wait)
    finally:
        _stop_group(server)
    print(f"viewer_check: screenshot of {rrd.name} written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.viewer_check"))
