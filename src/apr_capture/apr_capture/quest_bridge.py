"""quest_bridge node: Quest 3 hand tracking (WebXR page over WebSocket, or JSON over UDP) -> ROS 2.

Serves the WebXR page and its WebSocket on one HTTP(S) port (``/?token=...`` and ``/ws?token=...``),
listens for wire-format frames on a UDP port, and publishes ``apr_msgs/HandSkeleton`` on
``<topic_prefix>/left/skeleton`` and ``<topic_prefix>/right/skeleton`` (sensor-data QoS; relative to
the node's namespace, default ``/apr``: ``/apr/hands/left/skeleton``). ``hand_markers`` draws them.
Everything that is dropped is counted and warned about at most every two seconds.

With ``sim_relay`` (default on) it also passes the live mirror's state back to pages that send
``{"type": "sim_subscribe"}``: ``mirror/view`` (the view model), ``sim/hands/{side}/joint_states``,
``piano/keys`` and ``piano/notes`` (``apr_capture.sim_relay``: latest-only frames at most
``sim_rate`` a second, a bounded ring of note events; a slow or gone page never holds anything up).
A page that also sends ``{"type": "overlay_subscribe"}`` (recording a reference, no mirror) gets the
retargeted hands to draw over the player's own: the hands' view model, built once, and
hand_retargeter's ``<topic_prefix>/{side}/joint_states`` with their limit flags, subscribed only once
a page asks.
"""

from __future__ import annotations

import asyncio
import gc
import hmac
import json
import secrets
import signal
import threading
import time
from http import HTTPStatus
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import rclpy
from apr_hand.constants import SIDES
from apr_hand.node_cli import DEFAULT_NAMESPACE, declare, parse_node_args
from apr_hand.qos import LATCHED_QOS, RELIABLE_QOS
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Response

from apr_hand import topics
from apr_msgs.msg import HandSkeleton

from .bridge_core import BridgeConfig, BridgeCore, control_message
from .errors import WireFormatError
from .sim_relay import SimRelay
from .skeleton_msg import hand_to_msg
from .tls import default_cert_dir, ensure_self_signed_cert, local_names, server_context
from .wire import WireLimits, decode_json

PARAMS: dict[str, tuple[object, str]] = {
    "bind_address": ("127.0.0.1", "address to listen on (0.0.0.0 for the Wi-Fi route)"),
    "port": (8765, "HTTP(S) + WebSocket port of the page"),
    "udp_port": (8766, "UDP port for JSON frames from native apps (0 disables)"),
    "token": ("", "pairing token required in the page URL, WebSocket URL and UDP frames (empty: random)"),
    "https": (False, "serve HTTPS/WSS with a self-signed certificate (needed for WebXR over Wi-Fi)"),
    "cert_dir": ("", "where the self-signed certificate is kept (empty: $ROS_HOME/apr_capture/tls)"),
    "max_rate": (120.0, "frames per second accepted per sender; more is dropped as a flood"),
    "max_frame_bytes": (65536, "largest accepted frame in bytes"),
    "max_clients": (4, "simultaneous WebSocket clients"),
    "max_future_s": (0.5, "reject capture times further ahead of the bridge clock than this"),
    "max_age_s": (5.0, "reject capture times older than this"),
    "tracking_timeout_s": (0.3, "publish a hand as lost after this long without frames"),
    "time_source": ("capture", "'capture' (stamp = frame t) or 'receive' (stamp = arrival time)"),
    "frame_id": ("quest_local", "frame_id when a frame names none"),
    "sim_relay": (True, "relay hand_mirror's view, sim hands, keys and notes to pages that subscribe"),
    "sim_namespace": ("", "namespace of hand_mirror's topics (empty: the bridge's own, default /apr)"),
    "sim_rate": (72.0, "most sim frames a second sent to one page (the newest one; none are queued)"),
    "topic_prefix": (
        topics.HANDS,
        "topics are <prefix>/left/skeleton and <prefix>/right/skeleton (relative: under the namespace)",
    ),
}


def _web_asset(name: str) -> str:
    return resources.files("apr_capture").joinpath("web", name).read_text(encoding="utf-8")


class QuestBridge(Node):
    """Thin ROS shell around BridgeCore: owns the publishers and the network listeners."""

    def __init__(self, overrides=None) -> None:
        super().__init__("quest_bridge", namespace=DEFAULT_NAMESPACE, parameter_overrides=overrides or [])
        p = declare(self, PARAMS)
        self.p = p
        self.token = str(p["token"]) or secrets.token_urlsafe(12)
        limits = WireLimits(max_frame_bytes=int(p["max_frame_bytes"]))
        self.core = BridgeCore(
            BridgeConfig(
                max_rate=float(p["max_rate"]),
                max_future_s=float(p["max_future_s"]),
                max_age_s=float(p["max_age_s"]),
                tracking_timeout_s=float(p["tracking_timeout_s"]),
                time_source=str(p["time_source"]),
                limits=limits,
            ),
            token=self.token,
        )
        self.pubs = {
            side: self.create_publisher(
                HandSkeleton, topics.skeleton(SIDES[side], p["topic_prefix"]), qos_profile_sensor_data
            )
            for side in (0, 1)
        }

        self.ws_clients = 0
        self.msgs = {side: HandSkeleton() for side in (0, 1)}
        self.html = _web_asset("index.html").replace("{{TOKEN}}", self.token)
        self.js = _web_asset("hands.js")
        self.sim_js = _web_asset("sim_view.js")
        self.sim = SimRelay()
        self._sim_wakes: set[asyncio.Event] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._overlay_subscribed, self._overlay_lock = False, threading.Lock()
        if p["sim_relay"]:
            self._subscribe_sim()

    # --- the live mirror's state, back to the page (sim_relay) -----------------------------------
    def _subscribe_sim(self) -> None:
        ns = str(self.p["sim_namespace"]).rstrip("/")

        def name(topic: str) -> str:
            return f"{ns}/{topic}" if ns else topic

        def stamp(msg) -> float:
            return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec

        def view(msg: String) -> None:
            self._relayed(self.sim.set_view(msg.data))

        self.create_subscription(String, name(topics.MIRROR_VIEW), view, LATCHED_QOS)
        for side in SIDES:

            def hand(msg: JointState, side=side) -> None:
                self._relayed(self.sim.set_hand(side, stamp(msg), msg.position))

            topic = name(topics.joint_states(side, topics.SIM_HANDS))
            self.create_subscription(JointState, topic, hand, qos_profile_sensor_data)

        def keys(msg: JointState) -> None:
            self._relayed(self.sim.set_keys(stamp(msg), msg.position, msg.effort))  # effort: active

        def notes(msg: JointState) -> None:  # position: MIDI note, velocity: MIDI velocity (0 = off)
            self._relayed(self.sim.add_notes(stamp(msg), msg.position, msg.velocity))

        self.create_subscription(JointState, name(topics.KEYS), keys, qos_profile_sensor_data)
        self.create_subscription(JointState, name(topics.NOTES), notes, RELIABLE_QOS)

    def _subscribe_overlay(self) -> None:
        """The retargeted hands for pages that draw them over the player's own (the first
        ``overlay_subscribe``; a bridge no page asks never deserialises them): their view model,
        built once from ``hands_model()``, and hand_retargeter's ``hands/{side}/joint_states``."""
        with self._overlay_lock:  # two pages may ask at once, each from an executor thread
            if self._overlay_subscribed:
                return
            self._overlay_subscribed = True
        from apr_hand.model import hands_model
        from apr_hand.view_model import hand_view_message

        self.sim.set_hand_view(hand_view_message(hands_model()))
        prefix = str(self.p["topic_prefix"])
        for side in SIDES:

            def joints(msg: JointState, side=side) -> None:
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                self._relayed(self.sim.set_retarget(side, stamp, msg.position, msg.effort))

            topic = topics.joint_states(side, prefix)
            self.create_subscription(JointState, topic, joints, qos_profile_sensor_data)
        self._relayed(True)

    def _relayed(self, ok: bool) -> None:
        """Wake every subscribed page's sender (called on the ROS thread)."""
        if not ok:
            self.get_logger().warning(
                f"refused a mirror message ({self.sim.last_refusal}; {self.sim.refused} so far)",
                throttle_duration_sec=2.0,
            )
            return
        loop = self._loop
        if loop is not None and self._sim_wakes:
            for wake in list(self._sim_wakes):
                loop.call_soon_threadsafe(wake.set)

    async def _sim_sender(self, ws: ServerConnection, cursor) -> None:
        """Send one page what is new in the relay, at most ``sim_rate`` times a second."""
        wake = asyncio.Event()
        wake.set()  # the current view and frame right away
        self._sim_wakes.add(wake)
        period = 1.0 / max(float(self.p["sim_rate"]), 1.0)
        try:
            while True:
                await wake.wait()
                wake.clear()
                for text in self.sim.pending(cursor):
                    await ws.send(text)  # a slow page waits here alone; its frames are overwritten
                await asyncio.sleep(period)
        except ConnectionClosed:
            pass
        finally:
            self._sim_wakes.discard(wake)

    # --- frame handling -------------------------------------------------------------------------
    def on_payload(self, data, sender: object, need_token: bool) -> None:
        """Gate one payload and publish its hands; drops are counted and warned about."""
        now = time.time()
        try:
            accepted = self.core.ingest(data, sender, now, need_token)
        except WireFormatError as exc:
            self.dropped(exc, now)
            return
        self.publish(accepted)

    def dropped(self, exc: WireFormatError, now: float) -> None:
        n = self.core.drops.drop(exc.kind, now)
        if n is not None:
            total = self.core.drops.counts[exc.kind]
            self.get_logger().warning(f"dropped {n} frame(s) [{exc.kind}, {total} total]: {exc}")

    def publish(self, accepted) -> None:
        for a in accepted:
            side = a.hand.handedness
            # One reusable message per side: publishing only ever happens on the asyncio thread.
            msg = hand_to_msg(a.hand, a.stamp, a.frame_id or self.p["frame_id"], self.msgs[side])
            self.pubs[side].publish(msg)

    def status_report(self) -> dict:
        return {
            "type": "status",
            "subscribers": {SIDES[s]: pub.get_subscription_count() for s, pub in self.pubs.items()},
            "accepted": self.core.accepted,
            "dropped": dict(self.core.drops.counts),
            "sim_refused": dict(self.sim.refused),
            "sim_pages": len(self._sim_wakes),
        }

    # --- network --------------------------------------------------------------------------------
    def _authorised(self, query: str) -> bool:
        tok = parse_qs(query).get("token", [""])[0]
        return hmac.compare_digest(tok.encode(), self.token.encode())

    def process_request(self, connection: ServerConnection, request) -> Response | None:
        url = urlsplit(request.path)
        if not self._authorised(url.query):
            return connection.respond(HTTPStatus.FORBIDDEN, "pairing token missing or wrong\n")
        if url.path == "/ws":
            if self.ws_clients >= int(self.p["max_clients"]):
                return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE, "too many clients\n")
            return None  # proceed with the WebSocket handshake
        assets = {"/": (self.html, "text/html"), "/index.html": (self.html, "text/html")}
        assets["/hands.js"] = (self.js, "text/javascript")
        assets["/sim_view.js"] = (self.sim_js, "text/javascript")
        if url.path not in assets:
            return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")
        body, ctype = assets[url.path]
        headers = Headers({"Content-Type": f"{ctype}; charset=utf-8", "Cache-Control": "no-store"})
        return Response(200, "OK", headers, body.encode("utf-8"))

    async def ws_handler(self, ws: ServerConnection) -> None:
        self.ws_clients += 1
        sender = ("ws", ws.remote_address)
        sim_task: asyncio.Task | None = None
        cursor = self.sim.cursor()
        try:
            await ws.send(json.dumps({"type": "hello", "max_rate": float(self.p["max_rate"])}))
            async for message in ws:
                now = time.time()
                try:
                    obj = decode_json(message, self.core.config.limits)
                    kind = control_message(obj)
                except WireFormatError as exc:
                    self.dropped(exc, now)
                    continue
                if kind == "sync":
                    await ws.send(json.dumps({"type": "sync", "t0": obj.get("t0"), "t1": time.time()}))
                elif kind == "status":
                    await ws.send(json.dumps(self.status_report()))
                elif kind in ("sim_subscribe", "overlay_subscribe"):
                    if not self.p["sim_relay"]:
                        continue
                    if kind == "overlay_subscribe" and not cursor.overlay:
                        cursor.overlay = True  # read by this page's sender from now on
                        await asyncio.get_running_loop().run_in_executor(None, self._subscribe_overlay)
                    if sim_task is None:
                        sim_task = asyncio.create_task(self._sim_sender(ws, cursor))
                else:
                    self.on_payload(obj, sender, need_token=False)  # the URL carried the token
        except ConnectionClosed:
            pass
        finally:
            if sim_task is not None:
                sim_task.cancel()
            self.ws_clients -= 1
            self.core.reset_sender(sender)

    async def watchdog(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            self.publish(self.core.expire(time.time()))

    async def serve(self, stop: asyncio.Event) -> None:
        host, port = str(self.p["bind_address"]), int(self.p["port"])
        ssl_ctx = None
        if self.p["https"]:
            cert_dir = Path(str(self.p["cert_dir"]) or default_cert_dir())
            cert, key = ensure_self_signed_cert(cert_dir, local_names() + [host])
            ssl_ctx = server_context(cert, key)
            self.get_logger().info(f"TLS certificate: {cert}")
        bridge = self

        class Udp(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr) -> None:
                bridge.on_payload(data, ("udp", addr[0]), need_token=True)

        loop = asyncio.get_running_loop()
        self._loop = loop
        transport = None
        max_ws = 4 * int(self.p["max_frame_bytes"])  # larger messages close the connection
        server = await serve(
            self.ws_handler, host, port, process_request=self.process_request, ssl=ssl_ctx, max_size=max_ws
        )
        if int(self.p["udp_port"]) > 0:
            transport, _ = await loop.create_datagram_endpoint(
                Udp, local_addr=(host, int(self.p["udp_port"]))
            )
        scheme = "https" if ssl_ctx else "http"
        shown = "localhost" if host in ("127.0.0.1", "0.0.0.0") else host
        self.get_logger().info(
            f"listening: page {scheme}://{shown}:{port}/?token={self.token}  "
            f"udp {host}:{self.p['udp_port']}  "
            f"topics {self.resolve_topic_name(str(self.p['topic_prefix']))}/{{left,right}}/skeleton"
        )
        dog = asyncio.create_task(self.watchdog())
        await stop.wait()
        dog.cancel()
        if transport is not None:
            transport.close()
        server.close(close_connections=True)
        try:  # an idle keep-alive HTTP client must not hold up Ctrl-C
            await asyncio.wait_for(server.wait_closed(), timeout=2.0)
        except TimeoutError:
            self.get_logger().warning("some connections did not close within 2 s; exiting anyway")
        self.get_logger().info(
            f"stopped: accepted {self.core.accepted} frames, dropped {dict(self.core.drops.counts)}"
        )


def main(argv: list[str] | None = None) -> None:
    """Console entry point: ``quest_bridge [--port N ...] [--ros-args -p name:=value ...]``."""
    overrides, ros_argv = parse_node_args("quest_bridge", __doc__.splitlines()[0], PARAMS, argv)
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    node = QuestBridge(overrides)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # What start-up made lives as long as the process: kept out of the collector, a full collection
    # no longer stalls a frame's way through the bridge for tens of ms.
    gc.collect()
    gc.freeze()
    spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
    spinner.start()

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await node.serve(stop)

    try:
        asyncio.run(run())
    except OSError as exc:
        node.get_logger().error(f"cannot listen on {node.p['bind_address']}:{node.p['port']}: {exc}")
        raise SystemExit(1) from None
    finally:
        # Shut the context first so the spinning thread leaves its wait, then tear down.
        rclpy.try_shutdown()
        spinner.join(timeout=2.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


def _spin(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass


if __name__ == "__main__":
    main()
