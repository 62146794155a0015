"""Test support for the WebXR page: Meta's IWER (a WebXR runtime emulating a Quest 3) fetched with npm,
and headless Chromium driven over the DevTools protocol.

IWER is test-only: it is downloaded at test time (``npm pack``, pinned version and integrity) into
``tests/.cache/`` (gitignored) and put into the page by the DevTools protocol before the page's own
scripts run. The bridge never serves it, so a real headset always runs its own WebXR runtime.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
import signal
import subprocess
import tarfile
import tempfile
import time
import urllib.request
from contextlib import ExitStack
from pathlib import Path

from websockets.sync.client import connect

TESTS = Path(__file__).resolve().parent
IWER_VERSION = "2.5.0"
# sha512 of the npm tarball iwer-2.5.0.tgz: a changed upload fails loudly instead of testing
# against an unknown runtime.
IWER_INTEGRITY = (
    "sha512-grq7iMyWo4s2DYnATKLPPoAByhcNuwLjMHHOILrFU9q8EGHIEzHyUuq1mz+9Xqy6+xrYPn3Ho8Z9eymZCE+D6w=="
)
IWER_CACHE = Path(os.environ.get("APR_IWER_CACHE", TESTS / ".cache")) / f"iwer-{IWER_VERSION}"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
# SwiftShader WebGL: headless Chromium has no GPU, and WebXR layers need a WebGL context.
CHROMIUM_FLAGS = (
    "--headless=new --no-sandbox --enable-unsafe-swiftshader --use-angle=swiftshader "
    "--disable-background-networking --disable-component-update --disable-sync --no-first-run "
    "--disable-background-timer-throttling --disable-renderer-backgrounding "
    "--disable-backgrounding-occluded-windows"
).split()
# The 2D window IWER shows the XR layer in. SwiftShader composites it on the CPU every frame (at
# 800x600 ~1.2 cores of a 2-core machine, at 64x48 ~0.1): benches that only read stamps and the
# layer's own pixels open a tiny one; a headset has no such window.
WINDOW = (800, 600)


def ensure_iwer() -> Path:
    """Path of IWER's UMD build (defines the global ``IWER``), downloaded once into the cache."""
    script = IWER_CACHE / "iwer.js"
    if script.is_file():
        return script
    npm = shutil.which("npm")
    if npm is None:
        raise FileNotFoundError("npm not found: install it (apt-get install npm; .ci/run does)")
    IWER_CACHE.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=IWER_CACHE.parent) as tmp:
        env = {**os.environ, "npm_config_update_notifier": "false", "npm_config_fund": "false"}
        proc = subprocess.run(
            [npm, "pack", f"iwer@{IWER_VERSION}", "--pack-destination", tmp, "--json", "--silent"],
            capture_output=True,
            text=True,
            timeout=180,
            env=env,
            cwd=tmp,
        )
        tgz = Path(tmp) / f"iwer-{IWER_VERSION}.tgz"
        if proc.returncode != 0 or not tgz.is_file():
            raise RuntimeError(
                f"npm pack iwer@{IWER_VERSION} failed (rc {proc.returncode}): is the npm registry "
                f"reachable from here?\n{proc.stderr[-2000:]}"
            )
        digest = "sha512-" + base64.b64encode(hashlib.sha512(tgz.read_bytes()).digest()).decode()
        if digest != IWER_INTEGRITY:
            raise RuntimeError(f"iwer-{IWER_VERSION}.tgz has integrity {digest}, expected {IWER_INTEGRITY}")
        out = Path(tmp) / "out"
        out.mkdir()
        with tarfile.open(tgz) as tar:  # only the two files needed, by name (no path tricks)
            for member, name in (("package/build/iwer.js", "iwer.js"), ("package/LICENSE", "LICENSE")):
                (out / name).write_bytes(tar.extractfile(member).read())
        try:
            out.rename(IWER_CACHE)  # atomic: a parallel run either wins or finds it complete
        except OSError:
            if not script.is_file():
                raise
    return script


def iwer_init_script() -> str:
    """IWER's build and ``iwer_driver.js``: what a test puts into the page before its own scripts.
    Skips the test (fails it under CI) where Chromium or npm is missing."""
    from conftest import skip_unless_ci

    if not os.path.exists(CHROMIUM):
        skip_unless_ci("Debian chromium not installed (apt-get install chromium)")
    try:
        iwer = ensure_iwer()
    except FileNotFoundError as exc:
        skip_unless_ci(str(exc))
    return iwer.read_text() + "\n" + (TESTS / "iwer_driver.js").read_text()


class Chromium:
    """One headless Chromium (its own process group, loopback DevTools port) and its page target."""

    def __init__(
        self, profile_dir: Path, timeout: float = 30.0, window: tuple[int, int] = WINDOW, nice: int = 0
    ) -> None:
        self.console: list[str] = []
        self._id = 0
        self._stack = ExitStack()
        cmd = [CHROMIUM, *CHROMIUM_FLAGS, f"--window-size={window[0]},{window[1]}"]
        cmd += ["--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0"]
        cmd += [f"--user-data-dir={profile_dir}", "about:blank"]
        if nice:  # a lower CPU priority for the browser and every process it starts
            cmd = ["nice", "-n", str(nice), *cmd]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        try:
            port = self._devtools_port(profile_dir / "DevToolsActivePort", timeout)
            deadline = time.monotonic() + timeout
            while True:  # the first page target appears shortly after the port
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                    pages = [t for t in json.load(r) if t["type"] == "page"]
                if pages or time.monotonic() > deadline:
                    break
                time.sleep(0.1)
            if not pages:
                raise RuntimeError("Chromium opened no page target")
            url = pages[0]["webSocketDebuggerUrl"]
            self.ws = self._stack.enter_context(connect(url, max_size=None, open_timeout=timeout))
        except BaseException:
            self.close()
            raise

    def open_page(self, url: str, init_script: str, timeout: float = 30.0) -> None:
        """Load the bridge's page at ``url`` with ``init_script`` (IWER and its driver) run first,
        and wait until it is connected to its bridge and ready to start an XR session."""
        self.call("Runtime.enable")
        self.call("Page.enable")
        self.call("Page.addScriptToEvaluateOnNewDocument", source=init_script)
        self.call("Page.navigate", url=url)
        ready = "window.aprStats && aprStats.syncs > 0 && !document.getElementById('start').disabled"
        self.wait_for(ready, timeout, "page connected to its bridge")

    def _devtools_port(self, path: Path, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"Chromium exited with {self.proc.returncode} before opening DevTools")
            if path.is_file() and path.read_text().strip():
                return int(path.read_text().split()[0])
            time.sleep(0.05)
        raise TimeoutError(f"Chromium wrote no {path.name} within {timeout} s")

    def call(self, method: str, timeout: float = 20.0, **params) -> dict:
        """Send one DevTools command and return its result; events meanwhile are logged."""
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]
            self._event(msg)

    def _event(self, msg: dict) -> None:
        p = msg.get("params", {})
        if msg.get("method") == "Runtime.consoleAPICalled":
            self.console.append(
                p["type"] + ": " + " ".join(str(a.get("value", a.get("description"))) for a in p["args"])
            )
        elif msg.get("method") == "Runtime.exceptionThrown":
            d = p["exceptionDetails"]
            self.console.append("exception: " + str(d.get("exception", {}).get("description", d.get("text"))))

    def evaluate(self, expr: str, user_gesture: bool = False):
        """Evaluate a JS expression in the page (promises awaited) and return its JSON value."""
        res = self.call(
            "Runtime.evaluate",
            expression=expr,
            returnByValue=True,
            awaitPromise=True,
            userGesture=user_gesture,
        )
        if "exceptionDetails" in res:
            d = res["exceptionDetails"]
            raise RuntimeError(
                f"{expr[:80]!r} threw: {d.get('exception', {}).get('description', d.get('text'))}"
            )
        return res["result"].get("value")

    def wait_for(self, expr: str, timeout: float, what: str):
        """Poll a JS expression until it is truthy (every 50 ms, at most ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = self.evaluate(expr)
            if value:
                return value
            time.sleep(0.05)
        stats = self.evaluate("JSON.stringify(window.aprStats || null)")
        raise AssertionError(
            f"{what}: not within {timeout} s; page stats {stats}\nconsole: {self.console[-20:]}"
        )

    def close(self) -> None:
        """Stop Chromium and its helpers: exactly the process group this object started."""
        self._stack.close()
        for sig in (signal.SIGTERM, signal.SIGKILL):  # helpers may outlive the main process
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                continue
            time.sleep(0.2)
