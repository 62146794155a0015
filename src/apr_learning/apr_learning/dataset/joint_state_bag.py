"""Read Shadow Hand joint trajectories from a rosbag2 of sensor_msgs/JointState (rosbags, no ROS)."""

from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np
from apr_hand.spec import FEATURE_JOINTS, PREFIX, SIDES, Side, prefixed

from apr_hand import topics
from apr_learning.eval.task_metrics import MetricInputError

JOINT_STATE_TYPE: Final[str] = "sensor_msgs/msg/JointState"
DEFAULT_TOPICS: Final[dict[str, str]] = {s: topics.absolute(topics.joint_states(s)) for s in SIDES}


class BagReadError(MetricInputError):
    """The bag cannot be opened or holds no usable JointState messages."""


class NoJointStateError(BagReadError):
    """The bag has no sensor_msgs/JointState topic at all (e.g. a raw HandSkeleton capture)."""


def _side_of_topic(topic: str) -> Side | None:
    hits = [s for s in SIDES if s in topic.lower().split("/")]
    return hits[0] if len(hits) == 1 else None


def _extract(names: list[str], position: np.ndarray, side: Side, allow_bare: bool) -> np.ndarray | None:
    """The 18 FEATURE_JOINTS angles of ``side`` from one message, or None if they are not all there."""
    index = {n: i for i, n in enumerate(names)}
    wanted = prefixed(side, FEATURE_JOINTS)
    if not all(n in index for n in wanted):
        if not allow_bare:
            return None
        wanted = list(FEATURE_JOINTS)  # unprefixed names on a per-side topic
        if not all(n in index for n in wanted):
            return None
    return np.array([position[index[n]] for n in wanted], dtype=np.float64)


def read_joint_state_bag(
    path: str | Path, topics: dict[str, str] | None = None
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(side → (T, 18) FEATURE_JOINTS angles, side → (T,) bag times in s) from a rosbag2 folder/file.

    Reads the JointState ``topics`` (default :data:`DEFAULT_TOPICS`; any JointState topic if none of
    them is in the bag). Names are matched with ``hand_spec.prefixed`` (``lh_``/``rh_``); a topic
    whose name says ``left``/``right`` may also use unprefixed names. The hands may be sampled at
    different times: the metrics average each hand over its own samples.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise BagReadError(f"bag not found: {path}")
    topics = dict(DEFAULT_TOPICS if topics is None else topics)
    q: dict[str, list[np.ndarray]] = {s: [] for s in SIDES}
    t: dict[str, list[float]] = {s: [] for s in SIDES}
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated classes for unreadable input
        raise BagReadError(f"{path}: cannot open as a rosbag2 ({type(exc).__name__}: {exc})") from exc
    try:
        js = [c for c in reader.connections if c.msgtype == JOINT_STATE_TYPE]
        chosen = [c for c in js if c.topic in topics.values()] or js
        if not chosen:
            found = sorted({f"{c.topic} [{c.msgtype}]" for c in reader.connections})
            raise NoJointStateError(f"{path}: no {JOINT_STATE_TYPE} topic; the bag has {found}")
        for conn, stamp, raw in reader.messages(connections=chosen):
            msg = reader.deserialize(raw, conn.msgtype)
            names = list(msg.name)
            pos = np.asarray(msg.position, dtype=np.float64)
            if len(pos) != len(names):
                raise BagReadError(
                    f"{conn.topic}: JointState with {len(names)} names but {len(pos)} positions"
                )
            topic_side = _side_of_topic(conn.topic)
            for side in SIDES:
                bare_ok = topic_side == side and not any(n.startswith(tuple(PREFIX.values())) for n in names)
                row = _extract(names, pos, side, bare_ok)
                if row is not None:
                    q[side].append(row)
                    t[side].append(stamp * 1e-9)
    finally:
        reader.close()
    out_q = {s: np.stack(v) for s, v in q.items() if v}
    if not out_q:
        raise BagReadError(
            f"{path}: no JointState message on {[c.topic for c in chosen]} names all 18 FEATURE_JOINTS "
            f"of a hand (e.g. {prefixed('right', FEATURE_JOINTS[:2])}…)"
        )
    return out_q, {s: np.asarray(t[s]) for s in out_q}
