"""Headless Chromium driven through ChromeDriver's W3C WebDriver protocol (plain HTTP, no client library): load a
page, run a script in it, take a screenshot. Debian packages chromium and chromium-driver."""

from __future__ import annotations

import base64
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request

#: Flags for a closed network and a root user (the machine's own notes: without the background-networking
#: flags Chromium keeps trying to reach its services).
FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
         "--disable-dev-shm-usage"]


def binaries() -> tuple[str | None, str | None]:
    """(chromium, chromedriver) paths, None where absent."""
    return (shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome"),
            shutil.which("chromedriver"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _call(base: str, method: str, path: str, body=None, timeout: float = 60.0):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method=method, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=timeout) as r:
        return json.loads(r.read().decode())["value"]


def render(url: str, script: str, *, width: int = 1200, height: int = 3000) -> tuple[object, bytes]:
    """(the value ``script`` returns in the loaded page, a PNG screenshot of the window) for ``url``."""
    chromium, driver = binaries()
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen([driver, f"--port={port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    profile = tempfile.TemporaryDirectory(prefix="packmj_chromium_")
    try:
        for _ in range(100):
            try:
                if _call(base, "GET", "/status", timeout=2.0).get("ready"):
                    break
            except OSError:
                time.sleep(0.1)
        caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": chromium, "args": FLAGS + [f"--user-data-dir={profile.name}", f"--window-size={width},{height}"]}}}}
        sid = _call(base, "POST", "/session", caps)["sessionId"]
        try:
            _call(base, "POST", f"/session/{sid}/url", {"url": url})
            value = _call(base, "POST", f"/session/{sid}/execute/sync", {"script": script, "args": []})
            png = base64.b64decode(_call(base, "GET", f"/session/{sid}/screenshot"))
        finally:
            _call(base, "DELETE", f"/session/{sid}")
        return value, png
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        profile.cleanup()
