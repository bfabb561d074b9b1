"""Headless Chromium for the report tests (test_report, test_validation), stdlib only.

``DevTools`` drives Chromium through the DevTools protocol over
``--remote-debugging-pipe``. The tests that use it are skipped, saying why, when Chromium
is not installed (Debian: ``apt-get install chromium``; or set ``PRESSOPT_CHROMIUM`` to
the binary).
"""

from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import tempfile
import time

import pytest


def open_report(dt, url: str, n_figures: int) -> None:
    """Load the report at ``url`` and wait until each of its ``n_figures`` plots has drawn."""
    dt.attach()
    dt.send("Page.navigate", {"url": url})
    dt.wait("document.readyState === 'complete'", timeout=60)
    rendered = (
        "Array.from(document.querySelectorAll('.pressopt-figure.js-plotly-plot'))"
        ".filter(d => d.querySelector('.main-svg')).length"
    )
    assert dt.wait(f"{rendered} === {n_figures}", timeout=90) is True


def console_errors(events: list) -> list:
    """The exceptions, console errors and log errors among a page's DevTools events."""
    return [
        e["params"]
        for e in events
        if e.get("method") == "Runtime.exceptionThrown"
        or (
            e.get("method") == "Runtime.consoleAPICalled"
            and e["params"]["type"] in ("error", "assert")
        )
        or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")
    ]


def chromium() -> str | None:
    """The Chromium binary: $PRESSOPT_CHROMIUM, else the first on PATH; None if absent."""
    env = os.environ.get("PRESSOPT_CHROMIUM")
    if env:
        return env
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return None


CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--mute-audio",
    "--hide-scrollbars",
    "--enable-unsafe-swiftshader",  # software WebGL for the 3-D and parcoords
    "--remote-debugging-pipe",
]


class DevTools:
    """Chrome DevTools protocol over ``--remote-debugging-pipe`` (fd 3 in, fd 4 out)."""

    def __init__(self, binary: str, width: int = 1280, height: int = 900):
        self._tmp = tempfile.TemporaryDirectory()
        to_r, self._w = os.pipe()
        self._r, from_w = os.pipe()

        def child():  # runs in the child before exec: the pipe ends become fds 3 and 4
            a, b = os.dup(to_r), os.dup(from_w)  # never dup2(3, 3), which keeps CLOEXEC
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [
                binary,
                *CHROMIUM_FLAGS,
                f"--user-data-dir={self._tmp.name}",
                f"--window-size={width},{height}",
                "about:blank",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            preexec_fn=child,
            close_fds=False,
        )  # PEP 446: nothing else is inheritable
        os.close(to_r)
        os.close(from_w)
        self._buf, self._id, self.events, self.session = b"", 0, [], None

    def send(self, method, params=None, browser=False, timeout=30.0):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if self.session and not browser:
            msg["sessionId"] = self.session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + timeout
        while True:
            m = self._next(end - time.monotonic())
            if m is None:
                raise TimeoutError(f"no reply to {method} in {timeout} s")
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def _next(self, timeout):
        while b"\0" not in self._buf:
            if timeout <= 0 or not select.select([self._r], [], [], timeout)[0]:
                return None
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError("Chromium closed the DevTools pipe")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def attach(self):
        target = self.send("Target.createTarget", {"url": "about:blank"}, browser=True)
        self.session = self.send(
            "Target.attachToTarget", {"targetId": target["targetId"], "flatten": True}, browser=True
        )["sessionId"]
        for domain in ("Network", "Log", "Runtime", "Page"):
            self.send(f"{domain}.enable")

    def js(self, expression, timeout=30.0):
        r = self.send(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": True},
            timeout=timeout,
        )
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression[:80]!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait(self, expression, timeout=40.0, poll=0.1):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            value = self.js(expression)
            if value:
                return value
            time.sleep(poll)
        raise TimeoutError(f"{expression!r} still false after {timeout} s")

    def close(self):
        try:
            self.send("Browser.close", browser=True, timeout=5)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)
        self._tmp.cleanup()


#: skips a test, saying why, when there is no Chromium to run it in
needs_chromium = pytest.mark.skipif(
    chromium() is None,
    reason="Chromium is not installed (apt-get install chromium, or set "
    "PRESSOPT_CHROMIUM): the report's browser tests need it",
)
