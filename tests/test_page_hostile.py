"""The headset page against bad or hostile sim messages (issue 31): a stand-in bridge on loopback
serves the real page (index.html, hands.js, sim_view.js) to headless Chromium under IWER and sends
it malformed JSON, wrong shapes, out-of-range indices, non-finite numbers, oversized messages and bad
note events, then a real view and frames. The page refuses each bad message whole (counted, with a
reason), never stops its XR frame loop, plays only valid notes, and then draws the valid sim."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from importlib import resources

import pytest
from capture_helpers import free_port
from fake_mirror import _real_view
from test_sim_page import _sim_state
from webxr_support import Chromium, iwer_init_script

TOKEN = "hostiletoken"


def _view(bodies, boxes, placement=None) -> str:
    return json.dumps({"type": "sim_view", "version": 1, "placement": placement,
                       "model": {"bodies": bodies, "boxes": boxes}}, separators=(",", ":"))  # fmt: skip


BODY = {"name": "b", "parent": -1, "pos": [0, 0, 0], "quat": [1, 0, 0, 0], "joints": []}
BOX = {"body": 0, "kind": "key", "centre": [0, 0, 0], "quat": [1, 0, 0, 0], "half": [0.01] * 3,
       "rgba": [1, 1, 1, 1]}  # fmt: skip
HINGE = {"type": "hinge", "axis": [0, 0, 1], "anchor": [0, 0, 0], "ref": 0.0, "source": "left", "index": 0}
ARM = [0.0] * 27
# (message text, counted as a bad message by the page?)
HOSTILE: list[tuple[str, bool]] = [
    ("not json {", True),
    ("[]", True),  # JSON, not an object
    ('"a string"', True),
    (_view([{**BODY, "parent": 3}], []), True),  # a parent after its child
    (_view([{**BODY, "joints": [{**HINGE, "index": 999}]}], []), True),  # a joint reads no value
    (_view([{**BODY, "joints": [{**HINGE, "source": "constructor"}]}], []), True),  # not a source
    (_view([BODY], [{**BOX, "body": 42}]), True),  # a box on no body
    (_view([BODY], [{**BOX, "quat": [1, 0, 0]}]), True),
    (_view([BODY], [BOX]).replace('"half":[0.01,0.01,0.01]', '"half":[1e400,0.01,0.01]', 1), True),  # ∞
    (_view([BODY] * 3000, []), True),  # too many bodies
    (_view([BODY], [BOX], placement=[[1, 0, 0]]), True),
    (
        json.dumps(
            {"type": "sim_view", "version": 2, "placement": None, "model": {"bodies": [], "boxes": []}}
        ),
        True,
    ),
    (json.dumps({"type": "sim", "stamp": 1.0, "left": ARM[:26], "right": ARM}), True),
    (json.dumps({"type": "sim", "stamp": 1.0, "left": ["a"] * 27, "right": ARM}), True),
    (json.dumps({"type": "sim", "stamp": 1.0, "left": ARM, "right": ARM, "keys": [0] * 87}), True),
    (json.dumps({"type": "sim", "stamp": 1.0, "left": ARM, "right": ARM, "active": [1.5]}), True),
    (json.dumps({"type": "sim", "stamp": 1.0, "left": ARM, "right": ARM, "pad": "x" * 2_000_000}), False),
    (json.dumps({"type": "notes", "notes": [[0.0, [[60, 90]]]] * 10_000}), True),  # too many
    (
        json.dumps(
            {
                "type": "hand_view",
                "version": 1,
                "model": {"bodies": [BODY], "boxes": []},
                "palm": {"left": 0, "right": 0},
                "align": {"left": [[1]], "right": [[1]]},
            }
        ),
        True,
    ),
    (json.dumps({"type": "retarget", "stamp": 1.0, "left": {"q": [0] * 24, "limits": [2] * 24}}), True),
    (json.dumps({"type": "launch_missiles"}), False),  # not a sim message: ignored like any other
]
BAD_NOTES = [[300, 1], [60, -1], ["a", 1], [60], 7]  # each skipped, never played
GOOD_NOTES = [[64, 96], [64, 0]]


class StandInBridge:
    """A loopback WebSocket server speaking the bridge's page protocol (hello, sync) that sends
    ``HOSTILE`` and then a valid sim to the page that subscribes."""

    def __init__(self, view: str, frame: str) -> None:
        self.port = free_port()
        self.view, self.frame = view, frame
        self.web = resources.files("apr_capture").joinpath("web")
        self.loop = asyncio.new_event_loop()
        self.ready, self.sent_all = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.stop: asyncio.Event | None = None

    def _asset(self, name: str) -> str:
        return self.web.joinpath(name).read_text(encoding="utf-8").replace("{{TOKEN}}", TOKEN)

    def _request(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path = request.path.split("?")[0]
        if path == "/ws":
            return None
        assets = {"/": ("index.html", "text/html"), "/hands.js": ("hands.js", "text/javascript"),
                  "/sim_view.js": ("sim_view.js", "text/javascript")}  # fmt: skip
        if path not in assets:
            return connection.respond(404, "not found\n")
        name, ctype = assets[path]
        return Response(200, "OK", Headers({"Content-Type": ctype}), self._asset(name).encode())

    async def _handler(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        sender = None
        try:
            await ws.send(json.dumps({"type": "hello", "max_rate": 90.0}))
            async for text in ws:
                msg = json.loads(text)
                if msg.get("type") == "sync":
                    await ws.send(json.dumps({"type": "sync", "t0": msg["t0"], "t1": time.time()}))
                elif msg.get("type") == "sim_subscribe" and sender is None:
                    sender = asyncio.create_task(self._send(ws))
        except ConnectionClosed:  # the browser closed: the test is over
            pass
        finally:
            if sender is not None:
                sender.cancel()

    async def _send(self, ws) -> None:
        for text, _ in HOSTILE:
            await ws.send(text)
        await ws.send(json.dumps({"type": "notes", "notes": [[0.0, BAD_NOTES + GOOD_NOTES]], "missed": -5}))
        await ws.send(self.view)
        self.sent_all.set()
        for _ in range(20 * 240):  # frames, as a mirror would, until the page goes (4 min at most)
            await ws.send(self.frame)
            await asyncio.sleep(0.05)

    def _run(self) -> None:
        from websockets.asyncio.server import serve

        async def main() -> None:
            self.stop = asyncio.Event()
            async with serve(self._handler, "127.0.0.1", self.port, process_request=self._request,
                             max_size=None):  # fmt: skip
                self.ready.set()
                await self.stop.wait()

        self.loop.run_until_complete(main())

    def __enter__(self) -> StandInBridge:
        self.thread.start()
        assert self.ready.wait(30), "the stand-in bridge did not start"
        return self

    def __exit__(self, *exc) -> None:
        if self.stop is not None:
            self.loop.call_soon_threadsafe(self.stop.set)
        self.thread.join(timeout=30)


@pytest.mark.timeout(240)
def test_bad_and_hostile_sim_messages_are_refused_and_the_page_goes_on(tmp_path):
    init_script = iwer_init_script()
    state = _sim_state()
    frame = json.dumps({"type": "sim", "stamp": time.time(), "left": state["arm"]["left"],
                        "right": state["arm"]["right"], "keys": state["keys"], "active": state["active"],
                        "keys_stamp": 1.0})  # fmt: skip
    infinite = [text for text, _ in HOSTILE if "1e400" in text]
    assert len(infinite) == 1 and json.loads(infinite[0])["model"]["boxes"][0]["half"][0] == float("inf")
    with StandInBridge(_real_view(state), frame) as bridge:
        browser = Chromium(tmp_path / "chromium")
        try:
            browser.open_page(f"http://127.0.0.1:{bridge.port}/?token={TOKEN}&overlay=0", init_script)
            browser.evaluate("aprDriver.device.position.set(0, 1.6, 0)")
            browser.evaluate("document.getElementById('start').click()", user_gesture=True)
            assert bridge.sent_all.wait(60), "the stand-in bridge never got a sim_subscribe"
            browser.wait_for("aprStats.sim.views === 1 && aprStats.sim.drawn > 10", 60, "the valid sim drawn")
            frames0 = browser.evaluate("aprStats.frames")
            browser.wait_for(f"aprStats.frames > {frames0 + 20}", 30, "XR frames going on")
            stats = browser.evaluate("aprStats.sim")
        finally:
            browser.close()
    assert stats["badMessages"] == sum(bad for _, bad in HOSTILE), stats
    assert stats["drawErrors"] == 0 and stats["views"] == 1 and stats["calibrated"], stats
    assert stats["badNotes"] == len(BAD_NOTES) and stats["noteEvents"] == len(GOOD_NOTES), stats
    assert stats["missed"] == 0 and stats["active"] == list(state["active"]), stats
    assert stats["lastBad"], stats  # the reason of the last refusal is readable
