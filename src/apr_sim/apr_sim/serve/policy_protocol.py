"""The piano_sim ↔ policy_server protocol: a topic pair of std_msgs/Float32MultiArray + a JSON info topic.

Wire format (all topics ``policy/...``, relative to the nodes' namespace: ``/apr/policy/...`` by
default; a piano_sim talks only to a server in its own namespace):

* ``observation`` (piano_sim → server): ``data`` = the raw observation float32[obs_dim];
  ``layout.dim[0]`` = (label "observation", size obs_dim, stride obs_dim);
  ``layout.data_offset`` = the request's sequence number (uint32, wraps).
* ``action`` (server → piano_sim): ``data`` = the residual action float32[47];
  ``layout.dim[0]`` = (label "action", size 47, stride 47); ``layout.data_offset`` = the sequence
  number of the request it answers. A request the server cannot answer gets ``data = []`` and the
  label ``"error: <reason>"``.
* ``info`` (server, latched: transient-local, depth 1): std_msgs/String with JSON
  ``{"checkpoint", "obs_dim", "action_dim", "metadata", "node"}``, published once the policy is loaded.

Both QoS: reliable, keep-last 10, volatile. The client matches replies by sequence number, drops
stale ones, and validates every action (size, finiteness) before it is used.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, ClassVar, Final

import numpy as np
from apr_hand.spec import ACTION_DIM
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, String

from apr_hand import topics

OBSERVATION_TOPIC: Final[str] = topics.POLICY_OBSERVATION
ACTION_TOPIC: Final[str] = topics.POLICY_ACTION
INFO_TOPIC: Final[str] = topics.POLICY_INFO
OBSERVATION_LABEL: Final[str] = "observation"
ACTION_LABEL: Final[str] = "action"
ERROR_PREFIX: Final[str] = "error: "
SEQ_MOD: Final[int] = 2**32
MAX_ABS_ACTION: Final[float] = 1e3  # beyond this a residual is garbage, not a policy output


class ProtocolError(ValueError):
    """A message does not follow the policy protocol (wrong label, size or contents).

    ``kind`` names the class of fault in counters and logs (one word per subclass)."""

    kind: ClassVar[str] = "bad_message"


class LabelError(ProtocolError):
    """A message's layout does not carry the protocol's label."""

    kind: ClassVar[str] = "bad_label"


class ObservationSizeError(ProtocolError):
    """An observation of the wrong length for the served policy."""

    kind: ClassVar[str] = "wrong_size"


class NonFiniteError(ProtocolError):
    """An observation holding NaN or infinity."""

    kind: ClassVar[str] = "non_finite"


class RateLimitedError(ProtocolError):
    """A request above the server's request rate (a flood): rejected unanswered by the policy."""

    kind: ClassVar[str] = "rate_limited"


class BadActionError(ProtocolError):
    """A reply's action is unusable: wrong size, NaN/inf, absurd magnitude, or a server error."""

    kind: ClassVar[str] = "bad_action"


class ServerRejectedError(BadActionError):
    """The server answered with an error reply (it rejected the request or its policy failed)."""

    kind: ClassVar[str] = "server_rejected"


@dataclass(frozen=True)
class PolicyInfo:
    """What a policy server announces on ``INFO_TOPIC``."""

    checkpoint: str
    obs_dim: int | None
    action_dim: int
    metadata: dict[str, Any]
    node: str = ""

    def to_msg(self) -> String:
        """As a std_msgs/String holding JSON."""
        return String(data=json.dumps(self.__dict__, default=str))

    @classmethod
    def from_msg(cls, msg: String) -> PolicyInfo:
        """Parse an info message (``ProtocolError`` when it is not the expected JSON)."""
        try:
            d = json.loads(msg.data)
            return cls(
                checkpoint=str(d["checkpoint"]),
                obs_dim=None if d.get("obs_dim") is None else int(d["obs_dim"]),
                action_dim=int(d["action_dim"]),
                metadata=dict(d.get("metadata") or {}),
                node=str(d.get("node", "")),
            )
        except (ValueError, KeyError, TypeError) as exc:
            raise ProtocolError(f"bad policy info message {msg.data[:200]!r}: {exc}") from exc


def _array_msg(seq: int, label: str, data: np.ndarray | list[float]) -> Float32MultiArray:
    values = np.asarray(data, dtype=np.float32).reshape(-1)
    msg = Float32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=values.size, stride=values.size)]
    msg.layout.data_offset = int(seq) % SEQ_MOD
    msg.data = values.tolist()
    return msg


def encode_observation(seq: int, obs: np.ndarray) -> Float32MultiArray:
    """An observation request numbered ``seq``."""
    return _array_msg(seq, OBSERVATION_LABEL, obs)


def encode_action(seq: int, action: np.ndarray) -> Float32MultiArray:
    """A reply to request ``seq`` carrying ``action``."""
    return _array_msg(seq, ACTION_LABEL, action)


def encode_error(seq: int, reason: str) -> Float32MultiArray:
    """A reply to request ``seq`` saying why no action could be computed."""
    return _array_msg(seq, ERROR_PREFIX + reason[:500], [])


def message_seq(msg: Float32MultiArray) -> int:
    """The sequence number a message carries."""
    return int(msg.layout.data_offset)


def _label(msg: Float32MultiArray) -> str:
    return msg.layout.dim[0].label if msg.layout.dim else ""


def decode_observation(msg: Float32MultiArray, obs_dim: int | None = None) -> np.ndarray:
    """The observation of a request as float32[obs_dim] (``ProtocolError`` if malformed)."""
    if _label(msg) != OBSERVATION_LABEL:
        raise LabelError(f"observation message must be labelled {OBSERVATION_LABEL!r}, got {_label(msg)!r}")
    if obs_dim is not None and len(msg.data) != obs_dim:  # before any copy of a huge message
        raise ObservationSizeError(
            f"observation has {len(msg.data)} values, the policy expects obs_dim={obs_dim} "
            "(was the checkpoint trained for this song/env config?)"
        )
    obs = np.asarray(msg.data, dtype=np.float32).reshape(-1)
    if not np.all(np.isfinite(obs)):
        raise NonFiniteError(f"observation contains {int(np.sum(~np.isfinite(obs)))} non-finite values")
    return obs


def validate_action(action: Any, action_dim: int = ACTION_DIM) -> np.ndarray:
    """``action`` as float32[action_dim] if usable; ``BadActionError`` naming the problem otherwise."""
    try:
        arr = np.asarray(action, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise BadActionError(f"action is not numeric: {exc}") from exc
    if arr.shape != (action_dim,):
        raise BadActionError(f"action must have shape ({action_dim},), got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise BadActionError(
            f"action has {int(bad.sum())} non-finite values (first at index {np.argmax(bad)})"
        )
    if np.abs(arr).max(initial=0.0) > MAX_ABS_ACTION:
        raise BadActionError(f"action magnitude {float(np.abs(arr).max()):.3g} exceeds {MAX_ABS_ACTION:g}")
    return arr


def decode_action(msg: Float32MultiArray, action_dim: int = ACTION_DIM) -> np.ndarray:
    """The validated action of a reply; ``BadActionError`` for server errors and malformed actions."""
    label = _label(msg)
    if label.startswith(ERROR_PREFIX):
        raise ServerRejectedError(f"policy server error: {label[len(ERROR_PREFIX) :]}")
    if label != ACTION_LABEL:
        raise BadActionError(f"action message must be labelled {ACTION_LABEL!r}, got {label!r}")
    return validate_action(msg.data, action_dim)
