"""Read hand streams (HandSkeleton or JointState topics) from rosbag2 bags with rosbags, no ROS needed."""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np
from apr_capture.bag_repair import readable
from apr_capture.bag_types import typestore
from apr_capture.errors import BagRepairError
from apr_hand.spec import HAND_JOINTS, SIDES, Side, prefixed
from rosbags.rosbag2 import Reader
from rosbags.typesys.store import Typestore

from apr_hand import topics

SKELETON_TYPE: Final[str] = "apr_msgs/msg/HandSkeleton"
JOINT_STATE_TYPE: Final[str] = "sensor_msgs/msg/JointState"
SUPPORTED_TYPES: Final[tuple[str, str]] = (SKELETON_TYPE, JOINT_STATE_TYPE)
SKELETON_TOPICS: Final[dict[str, str]] = {s: topics.absolute(topics.skeleton(s)) for s in SIDES}
JOINT_STATE_TOPICS: Final[dict[str, str]] = {s: topics.absolute(topics.joint_states(s)) for s in SIDES}


class DatasetError(ValueError):
    """Base class: a bag cannot be turned into a reference dataset."""


class BagOpenError(DatasetError):
    """The path is not a readable rosbag2 directory (missing, no metadata.yaml, unknown storage)."""


class TruncatedBagError(DatasetError):
    """The bag's storage file ends early or is corrupt (an interrupted recording)."""


class BagNeedsRepairError(TruncatedBagError):
    """An interrupted recording (no metadata.yaml / no mcap footer): ``python -m
    apr_capture.bag_repair BAG`` recovers it, or ``--repair`` (``repair=True``) does so on the fly."""


class EmptyBagError(DatasetError):
    """The bag, or every selected topic, holds no messages."""


class TopicNotFoundError(DatasetError):
    """A requested topic is not in the bag."""


class WrongMessageTypeError(DatasetError):
    """A topic carries a message type the dataset builder cannot use."""


class MissingJointsError(DatasetError):
    """JointState messages lack some of the 24 Shadow joints of their hand."""


class NaNFrameError(DatasetError):
    """A frame marked valid holds NaN/inf values."""


def bag_typestore() -> Typestore:
    """Jazzy's standard types plus apr_msgs/msg/HandSkeleton (the capture package's shared typestore)."""
    return typestore()


@dataclass
class HandStream:
    """One hand's frames from one topic of one bag, in stamp order."""

    bag: str
    topic: str
    msgtype: str
    side: Side
    stamps: np.ndarray  # (N,) capture stamps, s
    valid: np.ndarray  # (N,) bool: retargetable / usable frame
    positions: np.ndarray | None = None  # (N, 26, 3) skeleton joint positions (skeleton topics)
    q24: np.ndarray | None = None  # (N, 24) HAND_JOINTS angles (JointState topics)
    notes: dict = field(default_factory=dict)


def _side_from_topic(topic: str) -> Side | None:
    parts = topic.lower().split("/")
    hits = [s for s in SIDES if s in parts]
    return hits[0] if len(hits) == 1 else None


def bag_dir(bag: Path | str) -> Path:
    """The rosbag2 directory of ``bag``: the path itself, or the folder of a given .mcap/.db3 file."""
    bag = Path(bag)
    if bag.is_file() and bag.suffix in (".mcap", ".db3") and (bag.parent / "metadata.yaml").is_file():
        return bag.parent
    return bag


REPAIR_HINT: Final[str] = "repair it: `python -m apr_capture.bag_repair BAG` (or pass --repair)"


def readable_bag(bag: Path | str, repair: bool = False) -> Path:
    """The bag to read for ``bag``: itself when finished; for an interrupted recording its repaired
    copy when ``repair`` (made or reused by apr_capture.bag_repair, which reports on stderr how many
    messages it recovered), else a BagNeedsRepairError naming the command."""
    try:
        return readable(bag, repair)
    except BagRepairError as exc:
        raise (TruncatedBagError if repair else BagNeedsRepairError)(str(exc)) from exc


def _open(bag: Path) -> Reader:
    readable_bag(bag)
    if not bag.exists():
        raise BagOpenError(f"{bag}: no such bag (pass the rosbag2 directory that holds metadata.yaml)")
    if not (bag / "metadata.yaml").is_file():
        raise BagOpenError(f"{bag}: cannot open as a rosbag2 bag (no metadata.yaml): pass the bag directory")
    try:
        reader = Reader(bag)
        reader.open()
    except Exception as exc:  # rosbags raises several types for corrupt metadata or storage files
        raise TruncatedBagError(
            f"{bag}: cannot read the bag's storage ({type(exc).__name__}: {exc}); the recording was probably "
            f"interrupted: {REPAIR_HINT.replace('BAG', str(bag))}"
        ) from exc
    return reader


def select_topics(bag: Path, topics: list[str] | None = None) -> list[tuple[str, str]]:
    """(topic, msgtype) pairs to read: the given ``topics``, or by default each hand's skeleton topic
    (else its joint_states topic). Raises TopicNotFoundError / WrongMessageTypeError."""
    reader = _open(bag_dir(bag))
    try:
        present = {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()
    listing = ", ".join(f"{t} [{m}]" for t, m in sorted(present.items())) or "none"
    if topics:
        chosen = []
        for t in topics:
            if t not in present:
                close = difflib.get_close_matches(t, list(present), n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise TopicNotFoundError(
                    f"{bag}: topic {t!r} not in the bag.{hint} Topics present: {listing}"
                )
            chosen.append((t, present[t]))
    else:
        chosen = []
        for s in SIDES:
            for t in (SKELETON_TOPICS[s], JOINT_STATE_TOPICS[s]):
                if t in present:
                    chosen.append((t, present[t]))
                    break
        if not chosen:
            raise TopicNotFoundError(
                f"{bag}: none of the default hand topics {list(SKELETON_TOPICS.values())} / "
                f"{list(JOINT_STATE_TOPICS.values())} is in the bag; pass --topics. Topics present: {listing}"
            )
    for t, m in chosen:
        if m not in SUPPORTED_TYPES:
            raise WrongMessageTypeError(
                f"{bag}: topic {t!r} has type {m}; the dataset builder reads {SKELETON_TYPE} (retargeted "
                f"offline) or {JOINT_STATE_TYPE} (Shadow joint angles). Topics present: {listing}"
            )
    return chosen


def _skeleton_stream(bag: str, topic: str, msgs: list) -> HandStream:
    n = len(msgs)
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs])
    pos = np.array([[(p.position.x, p.position.y, p.position.z) for p in m.poses] for m in msgs]).reshape(
        n, 26, 3
    )
    valid = np.array([bool(m.tracked) and bool(np.all(m.valid)) for m in msgs], dtype=bool)
    hands = {int(m.handedness) for m in msgs}
    side = _side_from_topic(topic)
    if len(hands) != 1 or hands - {0, 1}:
        raise WrongMessageTypeError(
            f"{bag}: {topic} mixes handedness values {sorted(hands)}; one hand a topic"
        )
    from_field: Side = SIDES[hands.pop()]
    if side is not None and side != from_field:
        raise WrongMessageTypeError(
            f"{bag}: {topic} is named for the {side} hand but carries {from_field} hands"
        )
    return HandStream(bag, topic, SKELETON_TYPE, from_field, stamps, valid, positions=pos)


def _joint_state_stream(bag: str, topic: str, msgs: list) -> HandStream:
    side = _side_from_topic(topic)
    if side is None:
        first = list(msgs[0].name)
        side = next((s for s in SIDES if prefixed(s, HAND_JOINTS)[0] in first), None)
    if side is None:
        raise MissingJointsError(
            f"{bag}: cannot tell the hand of {topic}: name it .../left/... or .../right/..."
        )
    wanted, bare = prefixed(side, HAND_JOINTS), list(HAND_JOINTS)
    q = np.empty((len(msgs), len(HAND_JOINTS)))
    for i, m in enumerate(msgs):
        index = {n: k for k, n in enumerate(m.name)}
        names = bare if all(n in index for n in bare) else wanted
        missing = [n for n in names if n not in index]
        if missing:
            raise MissingJointsError(
                f"{bag}: {topic} message {i} lacks joints {missing[:6]}{'...' if len(missing) > 6 else ''}: "
                f"JointState topics must carry all 24 {side} Shadow joints ({wanted[0]}...)"
            )
        pos = np.asarray(m.position, dtype=np.float64)
        q[i] = pos[[index[n] for n in names]]
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs])
    return HandStream(bag, topic, JOINT_STATE_TYPE, side, stamps, np.ones(len(msgs), bool), q24=q)


def read_hand_streams(bag: Path | str, topics: list[str] | None = None) -> list[HandStream]:
    """Every selected hand topic of ``bag`` as a HandStream (sorted by capture stamp)."""
    bag = bag_dir(bag)
    chosen = select_topics(bag, topics)
    store = bag_typestore()
    reader = _open(bag)
    raw: dict[str, list] = {t: [] for t, _ in chosen}
    try:
        conns = [c for c in reader.connections if c.topic in raw]
        for conn, _, data in reader.messages(connections=conns):
            raw[conn.topic].append(store.deserialize_cdr(data, conn.msgtype))
    except DatasetError:
        raise
    except Exception as exc:
        raise TruncatedBagError(
            f"{bag}: reading messages failed ({type(exc).__name__}: {exc}); the recording was probably "
            f"interrupted: {REPAIR_HINT.replace('BAG', str(bag))}"
        ) from exc
    finally:
        reader.close()
    if not any(raw.values()):
        raise EmptyBagError(
            f"{bag}: no messages on {[t for t, _ in chosen]}: nothing to build a dataset from"
        )
    streams = []
    for t, m in chosen:
        if not raw[t]:
            continue
        s = (
            _skeleton_stream(str(bag), t, raw[t])
            if m == SKELETON_TYPE
            else _joint_state_stream(str(bag), t, raw[t])
        )
        order = np.argsort(s.stamps, kind="stable")
        s.stamps, s.valid = s.stamps[order], s.valid[order]
        if s.positions is not None:
            s.positions = s.positions[order]
        if s.q24 is not None:
            s.q24 = s.q24[order]
        streams.append(s)
    return streams
