"""A small WebDriver BiDi client: enough to drive Debian's Firefox ESR with no geckodriver.

Firefox speaks the W3C WebDriver BiDi protocol itself when started with
``--remote-debugging-port``; commands and events are JSON over one WebSocket.
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from websockets.sync.client import ClientConnection, connect

FIREFOX = shutil.which("firefox-esr") or shutil.which("firefox") or "/usr/bin/firefox-esr"
STARTUP_SECONDS = 60
LISTENING = re.compile(rb"WebDriver BiDi listening on (ws://\S+)")


class BidiError(Exception):
    pass


class Firefox:
    """Headless Firefox in a throw-away profile, and one browsing context to drive."""

    def __init__(self, display: str | None = None) -> None:
        """Headless unless ``display`` names an X server (Xvfb), where WebGL has Mesa's GLX."""
        self.profile = Path(tempfile.mkdtemp(prefix="lom-firefox-"))
        # headless Firefox turns WebGL off on a machine with no GPU; the software path works
        (self.profile / "user.js").write_text(
            'user_pref("webgl.force-enabled", true);\nuser_pref("webgl.disabled", false);\n'
        )
        env = {**os.environ, "MOZ_CRASHREPORTER_DISABLE": "1", "LIBGL_ALWAYS_SOFTWARE": "1"}
        if display:
            env["DISPLAY"] = display
        self.stderr = (self.profile / "stderr.log").open("wb")
        self.proc = subprocess.Popen(
            [FIREFOX, *([] if display else ["--headless"]), "--no-remote",
             "--profile", str(self.profile), "--remote-debugging-port", "0",
             "--width", "1366", "--height", "800"],
            stdout=subprocess.DEVNULL,
            stderr=self.stderr,  # a file: a pipe nobody drains would stall Firefox once full
            env=env,
        )  # fmt: skip
        self.url = self._listening()
        self._stack = contextlib.ExitStack()
        self.ws: ClientConnection = self._stack.enter_context(
            connect(f"{self.url}/session", max_size=64 * 2**20)
        )
        self._ids = itertools.count(1)
        self.log: list[dict[str, Any]] = []
        self.send("session.new", capabilities={})
        self.send("session.subscribe", events=["log.entryAdded"])
        self.context = self.send("browsingContext.getTree")["contexts"][0]["context"]

    def _listening(self) -> str:
        deadline = time.monotonic() + STARTUP_SECONDS
        log = self.profile / "stderr.log"
        while time.monotonic() < deadline:
            if found := LISTENING.search(log.read_bytes()):
                return found.group(1).decode()
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        seen = log.read_bytes()
        self.close()
        raise BidiError(f"Firefox did not start its WebDriver BiDi server: {seen[-2000:]!r}")

    def send(self, method: str, **params: Any) -> Any:
        command_id = next(self._ids)
        self.ws.send(json.dumps({"id": command_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv(timeout=120))
            if message.get("type") == "event":
                if message["method"] == "log.entryAdded":
                    self.log.append(message["params"])
                continue
            if message.get("id") != command_id:
                continue
            if message.get("type") == "error":
                raise BidiError(f"{method}: {message.get('error')}: {message.get('message')}")
            return message["result"]

    def goto(self, url: str) -> None:
        self.send("browsingContext.navigate", context=self.context, url=url, wait="complete")

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression (promises awaited), as plain JSON."""
        found = self.send(
            "script.evaluate",
            expression=f"(async () => JSON.stringify(await ({expression})))()",
            target={"context": self.context},
            awaitPromise=True,
        )
        if found.get("type") == "exception":
            raise BidiError(found["exceptionDetails"]["text"])
        if "value" not in found["result"]:  # JSON.stringify(undefined)
            return None
        return json.loads(found["result"]["value"])

    def wait_for(self, expression: str, seconds: float = 30) -> Any:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.1)
        raise BidiError(f"still false after {seconds} s: {expression}")

    def errors(self) -> list[str]:
        self.send(
            "script.evaluate", expression="0", target={"context": self.context}, awaitPromise=False
        )
        return [e.get("text", "") for e in self.log if e.get("level") == "error"]

    def screenshot(self, path: Path) -> None:
        data = self.send("browsingContext.captureScreenshot", context=self.context)["data"]
        path.write_bytes(base64.b64decode(data))

    def close(self) -> None:
        try:
            if getattr(self, "ws", None) is not None:
                with contextlib.suppress(BidiError, OSError, TimeoutError):
                    self.send("session.end")
                self._stack.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            self.stderr.close()
            shutil.rmtree(self.profile, ignore_errors=True)
