"""Hands you can see: hand_markers' MarkerArrays, and a bag of a real graph (capture + sim) read back
with the ``mcap`` reader: marker and /clock channels with their schemas, sim-time stamps, and every
topic and field the Foxglove layout in docs/ plots."""

from __future__ import annotations

import json
import re
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
from apr_capture.hand_markers import BONES, skeleton_markers
from apr_hand.openxr import NUM_JOINTS, OPENXR_JOINTS, WRIST
from conftest import spawn_group
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from visualization_msgs.msg import Marker

from apr_msgs.msg import HandSkeleton

REPO = Path(__file__).resolve().parents[1]
LAYOUT = REPO / "docs" / "foxglove_layout.json"
PY = sys.executable


def _hand(side: int = 1, tracked: bool = True) -> HandSkeleton:
    msg = HandSkeleton()
    msg.header.frame_id = "quest_local"
    msg.header.stamp.sec = 12
    msg.handedness = side
    msg.tracked = tracked
    for i, pose in enumerate(msg.poses):
        pose.position.x, pose.position.y, pose.position.z = 0.01 * i, -0.02 * i, 1.0 + 0.001 * i
        pose.orientation.w = 1.0
    msg.valid = [tracked] * NUM_JOINTS
    return msg


def test_bones_form_one_tree_over_the_26_joints():
    assert len(BONES) == NUM_JOINTS - 1
    children = [c for _, c in BONES]
    assert sorted(children + [WRIST]) == list(range(NUM_JOINTS))  # every joint but the root once
    tips = {i for i, n in enumerate(OPENXR_JOINTS) if n.endswith("_tip")}
    assert tips.isdisjoint(p for p, _ in BONES)  # fingertips end their chains


def test_markers_of_a_tracked_hand():
    msg = _hand()
    joints, bones = skeleton_markers(msg).markers
    assert (joints.ns, joints.type, joints.action) == ("right_joints", Marker.SPHERE_LIST, Marker.ADD)
    assert (bones.ns, bones.type, bones.action) == ("right_bones", Marker.LINE_LIST, Marker.ADD)
    assert joints.header.frame_id == bones.header.frame_id == "quest_local"
    assert joints.header.stamp.sec == 12 and len(joints.points) == len(joints.colors) == NUM_JOINTS
    want = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
    # tol[any-x86]: float64 values copied into the markers: exact
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in joints.points], want)
    ends = np.array([[p.x, p.y, p.z] for p in bones.points]).reshape(-1, 2, 3)
    # tol[any-x86]: float64 values copied into the markers: exact
    np.testing.assert_allclose(ends, want[np.array(BONES)])


def test_invalid_joints_and_lost_hands():
    msg = _hand(side=0)
    msg.valid[WRIST] = False  # the root of six bones
    joints, bones = skeleton_markers(msg).markers
    assert joints.ns == "left_joints" and len(joints.points) == NUM_JOINTS - 1
    assert len(bones.points) == 2 * sum(WRIST not in b for b in BONES)
    lost = skeleton_markers(_hand(tracked=False)).markers
    assert [m.action for m in lost] == [Marker.DELETE, Marker.DELETE]
    assert [(m.ns, m.id) for m in lost] == [("right_joints", 0), ("right_bones", 1)]


# ---------------------------------------------------------------- a real graph, recorded
def _layout_fields() -> list[tuple[str, str, int | None]]:
    """(topic, field, index) of every path the layout plots, and (topic, "", None) of 3D/raw topics."""
    cfg = json.loads(LAYOUT.read_text())["configById"]
    out: list[tuple[str, str, int | None]] = []
    for panel in cfg.values():
        out += [(t, "", None) for t in panel.get("topics", {})]
        if "topicPath" in panel:
            out.append((panel["topicPath"], "", None))
        for path in panel.get("paths", []):
            m = re.fullmatch(r"(/[\w/]+)\.(\w+)\[(\d+)\]", path["value"])
            assert m, f"layout path {path['value']!r} is not /topic.field[i]"
            out.append((m[1], m[2], int(m[3])))
    return out


def _panels_in_tree(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels_in_tree(node["first"]) + _panels_in_tree(node["second"])


def test_layout_is_well_formed():
    data = json.loads(LAYOUT.read_text())
    shown = _panels_in_tree(data["layout"])
    assert sorted(shown) == sorted(data["configById"]), "every configured panel is placed exactly once"
    kinds = {p.split("!")[0] for p in shown}
    assert {"3D", "Plot", "StateTransitions"} <= kinds
    topics = {t for t, _, _ in _layout_fields()}
    assert {"/apr/hands/left/markers", "/apr/hands/right/markers", "/clock", "/apr/piano/keys"} <= topics


@pytest.fixture(scope="module")
def recorded_graph(tmp_path_factory, pianomime_dir):
    """synthetic capture -> capture_replay -> hand_markers + hand_retargeter, and piano_sim, into a bag."""
    tmp = tmp_path_factory.mktemp("graph_bag")
    capture, bag = tmp / "capture.jsonl", tmp / "bag"
    steps = 40
    topics = [
        f"/apr/hands/{s}/{k}" for s in ("left", "right") for k in ("skeleton", "markers", "joint_states")
    ]
    topics += [f"/apr/sim/hands/{s}/joint_states" for s in ("left", "right")]
    topics += ["/apr/piano/keys", "/apr/piano/sustain", "/apr/piano/goal", "/clock"]
    with spawn_group() as spawn:
        gen = spawn([PY, "-m", "apr_capture.synthetic_capture", "--out", str(capture), "--duration-s", "4"])
        assert gen.wait(timeout=60) == 0, gen.communicate()[0]
        rec = spawn([PY, "-m", "apr_capture.reference_recorder", "--out", str(bag), "--topics", *topics])
        markers = spawn([PY, "-m", "apr_capture.hand_markers"])
        retarget = spawn([PY, "-m", "apr_retarget.hand_retargeter"])
        sim = spawn(
            [PY, "-m", "apr_sim.serve.piano_sim", "--songs-dir", str(pianomime_dir)]
            + ["--max-steps", str(steps)]
            + ["--realtime", "--server-wait", "1"]
        )
        replay = spawn([PY, "-m", "apr_capture.capture_replay", "--input", str(capture)])
        for proc in (replay, sim):
            out, _ = proc.communicate(timeout=120)
            assert proc.returncode == 0, out[-3000:]
        for proc in (rec, markers, retarget):
            proc.send_signal(signal.SIGINT)
        rec_out, _ = rec.communicate(timeout=30)
        assert rec.returncode == 0, rec_out[-3000:]
    files = sorted(bag.glob("*.mcap"))
    assert len(files) == 1, (list(bag.iterdir()), rec_out[-2000:])
    return files[0], steps, rec_out


def test_recorded_mcap_has_marker_and_clock_channels_with_schemas(recorded_graph):
    path, steps, log = recorded_graph
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    want = {
        "/apr/hands/left/markers": "visualization_msgs/msg/MarkerArray",
        "/apr/hands/right/markers": "visualization_msgs/msg/MarkerArray",
        "/clock": "rosgraph_msgs/msg/Clock",
        "/apr/sim/hands/right/joint_states": "sensor_msgs/msg/JointState",
    }
    for topic, schema_name in want.items():
        assert topic in channels, f"{topic} not recorded; channels {sorted(channels)}\n{log[-2000:]}"
        schema = summary.schemas[channels[topic].schema_id]
        assert (schema.name, schema.encoding, channels[topic].message_encoding) == (
            schema_name,
            "ros2msg",
            "cdr",
        )
        assert schema.data, f"{topic}: empty schema text"
        assert summary.statistics.channel_message_counts[channels[topic].id] > 0, topic
    marker_schema = summary.schemas[channels["/apr/hands/right/markers"].schema_id].data.decode()
    assert "visualization_msgs/Marker[] markers" in marker_schema
    assert "MSG: visualization_msgs/Marker" in marker_schema  # dependencies embedded for readers
    assert "builtin_interfaces/Time clock" in summary.schemas[channels["/clock"].schema_id].data.decode()


def test_recorded_markers_and_sim_time(recorded_graph):
    path, steps, _ = recorded_graph
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        msgs: dict[str, list] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            msgs.setdefault(channel.topic, []).append((message.log_time, decoded))
    # Markers: the synthetic hands are tracked, so joints and bones are drawn in the capture frame.
    drawn = [m for _, arr in msgs["/apr/hands/right/markers"] for m in arr.markers if m.action == Marker.ADD]
    spheres = [m for m in drawn if m.type == Marker.SPHERE_LIST]
    lines = [m for m in drawn if m.type == Marker.LINE_LIST]
    skeleton_frames = {m.header.frame_id for _, m in msgs["/apr/hands/right/skeleton"]}
    assert (
        spheres and lines and {m.header.frame_id for m in drawn} == skeleton_frames == {"quest_local_floor"}
    )
    layout = json.loads(LAYOUT.read_text())["configById"]["3D!apr_hands"]
    assert layout["followTf"] == "quest_local_floor"  # the frame the WebXR page and the replay use
    assert len(spheres[-1].points) == NUM_JOINTS and len(lines[-1].points) == 2 * len(BONES)
    # /clock: sim time, +50 ms a control step from 0, whatever the wall clock did.
    clock = [c.clock.sec + 1e-9 * c.clock.nanosec for _, c in msgs["/clock"]]
    assert clock[0] == 0.0 and clock == sorted(clock)
    # tol[any-x86]: stamps are integer ns: 1e-9 s is their quantisation
    np.testing.assert_allclose(np.diff(clock), 0.05, atol=1e-9)
    # tol[any-x86]: integer-ns stamps; rel 1e-6 ≫ quantisation
    assert clock[-1] == pytest.approx(steps * 0.05)
    sim = [
        m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        for _, m in msgs["/apr/sim/hands/right/joint_states"]
    ]
    assert set(np.round(sim, 6)) <= set(np.round(clock, 6)), "sim topics are stamped with sim time"


def test_every_layout_path_exists_in_the_recorded_bag(recorded_graph):
    path, _, _ = recorded_graph
    last: dict[str, object] = {}
    with path.open("rb") as fh:
        for _s, channel, _m, decoded in make_reader(
            fh, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            last[channel.topic] = decoded
    for topic, field, index in _layout_fields():
        assert topic in last, f"the layout shows {topic}, which the graph's bag does not have"
        if field:
            values = getattr(last[topic], field)
            assert index < len(values), f"layout plots {topic}.{field}[{index}], message has {len(values)}"
