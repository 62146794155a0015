"""SimRelay: what the bridge passes from the live mirror back to the headset page (issue 31).

The mirror (``hand_mirror``) publishes its view model on ``mirror/view`` (latched JSON, see
``apr_sim.serve.sim_view``), both sim hands' 27 arm joints on ``sim/hands/{side}/joint_states``,
the 88 key angles on ``piano/keys`` and note events on ``piano/notes``. The bridge's ROS thread
hands them to a ``SimRelay``; each page that asked for the sim (``{"type": "sim_subscribe"}``) has
a ``SimCursor`` its sender task reads from on the asyncio thread. Nothing waits on a page:

* the view and the sim frame are *latest only*: a page that lags gets the newest frame, never a
  queue of old ones, and the ROS callbacks only overwrite a slot;
* note events (the page's WebAudio must not miss one) go into one bounded ring (``max_notes``); a
  page that falls further behind is told how many it missed (``"missed"``) and goes on;
* malformed input (bad JSON, wrong lengths, NaN) is refused with a count and a reason, and the
  last good value stays.

While a reference is recorded (no mirror), a page that also sent ``{"type": "overlay_subscribe"}``
gets the retargeted hands it draws over the player's own: ``hand_view`` once
(``apr_hand.view_model.hand_view_message``) and, latest only, ``retarget`` frames of
``hands/{side}/joint_states`` (hand_retargeter's 24 angles and its limit flags, ``effort``).

Pure Python, no ROS and no asyncio: ``quest_bridge`` wires it; ``tests/test_sim_relay.py`` tests it.
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

NUM_ARM_JOINTS: Final[int] = 27
NUM_HAND_JOINTS: Final[int] = 24
NUM_KEYS: Final[int] = 88
MAX_VIEW_BYTES: Final[int] = 1 << 20  # the view model is ~60 KB
VIEW_VERSION: Final[int] = 1  # apr_sim.serve.sim_view.VIEW_VERSION (apr_capture does not import apr_sim)


class SimInputError(ValueError):
    """A mirror message the relay refuses (the message says which and why)."""


def _finite(values: Sequence[float], n: int, what: str) -> list[float]:
    out = [float(v) for v in values]
    if len(out) != n:
        raise SimInputError(f"{what}: {len(out)} values, expected {n}")
    if not all(math.isfinite(v) for v in out):
        raise SimInputError(f"{what}: NaN or inf")
    return out


@dataclass
class SimCursor:
    """One page's place in the relay: what it has been sent."""

    view_seq: int = 0
    frame_seq: int = 0
    note_seq: int = 0
    overlay: bool = False  # the page asked for the retargeted hands too
    hand_view_seq: int = 0
    retarget_seq: int = 0


@dataclass
class SimRelay:
    """Latest view and frame, and a ring of note events (module docstring)."""

    max_notes: int = 512
    refused: dict[str, int] = field(default_factory=dict)
    last_refusal: str = ""

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._view: str | None = None
        self._view_seq = 0
        self._hands: dict[str, list[float]] = {}
        self._keys: list[float] | None = None
        self._active: list[int] = []
        self._keys_stamp: float | None = None
        self._stamp = 0.0
        self._frame_seq = 0
        self._notes: deque[tuple[int, list]] = deque(maxlen=self.max_notes)
        self._note_seq = 0
        self._hand_view: str | None = None
        self._hand_view_seq = 0
        self._retarget: dict[str, dict] = {}
        self._retarget_stamp = 0.0
        self._retarget_seq = 0

    def _refuse(self, kind: str, exc: Exception) -> None:
        self.refused[kind] = self.refused.get(kind, 0) + 1
        self.last_refusal = f"{kind}: {exc}"

    # --- from the ROS thread ------------------------------------------------------------------------
    def set_view(self, text: str) -> bool:
        """``mirror/view``'s JSON; False (and counted) when it is not a view model this page reads."""
        try:
            if len(text) > MAX_VIEW_BYTES:
                raise SimInputError(f"{len(text)} bytes, more than {MAX_VIEW_BYTES}")
            obj = json.loads(text)
            if not isinstance(obj, dict) or obj.get("type") != "sim_view":
                raise SimInputError("not a sim_view message")
            if obj.get("version") != VIEW_VERSION:
                raise SimInputError(f"version {obj.get('version')!r}, this bridge relays {VIEW_VERSION}")
        except (ValueError, TypeError) as exc:
            self._refuse("view", exc)
            return False
        with self._lock:
            self._view, self._view_seq = text, self._view_seq + 1
        return True

    def set_hand(self, side: str, stamp: float, positions: Sequence[float]) -> bool:
        """One sim hand's 27 arm joints (``ARM_JOINTS`` order) at ``stamp`` (s)."""
        try:
            if side not in ("left", "right"):
                raise SimInputError(f"side {side!r}")
            q = _finite(positions, NUM_ARM_JOINTS, f"{side} joints")
        except (SimInputError, TypeError, ValueError) as exc:
            self._refuse("hand", exc)
            return False
        with self._lock:
            self._hands[side] = q
            self._stamp = max(self._stamp, float(stamp))
            self._frame_seq += 1
        return True

    def set_keys(self, stamp: float, angles: Sequence[float], activations: Sequence[float] = ()) -> bool:
        """The 88 key hinge angles (rad) at ``stamp`` (s), and which keys count as pressed
        (``piano/keys``' efforts: 1 active, 0 not; empty: none)."""
        try:
            k = _finite(angles, NUM_KEYS, "key angles")
            act = _finite(activations, NUM_KEYS, "key activations") if len(activations) else [0.0] * NUM_KEYS
        except (SimInputError, TypeError, ValueError) as exc:
            self._refuse("keys", exc)
            return False
        with self._lock:
            self._keys = k
            self._active = [i for i, a in enumerate(act) if a > 0.5]
            self._keys_stamp = float(stamp)
            self._stamp = max(self._stamp, float(stamp))
            self._frame_seq += 1
        return True

    def add_notes(self, stamp: float, notes: Sequence[float], velocities: Sequence[float]) -> bool:
        """One ``piano/notes`` message: MIDI notes and velocities (0 = note-off)."""
        try:
            if len(notes) != len(velocities) or len(notes) > NUM_KEYS:
                raise SimInputError(f"{len(notes)} notes, {len(velocities)} velocities")
            events = [[int(n), int(v)] for n, v in zip(notes, velocities, strict=True)]
            if not all(0 <= n <= 127 and 0 <= v <= 127 for n, v in events):
                raise SimInputError("note or velocity outside 0..127")
        except (SimInputError, TypeError, ValueError, OverflowError) as exc:
            self._refuse("notes", exc)
            return False
        if not events:
            return True
        with self._lock:
            self._note_seq += 1
            self._notes.append((self._note_seq, [float(stamp), events]))
        return True

    def set_hand_view(self, text: str) -> None:
        """The retargeted hands' view model (the bridge builds it: trusted, not checked)."""
        with self._lock:
            self._hand_view, self._hand_view_seq = text, self._hand_view_seq + 1

    def set_retarget(
        self, side: str, stamp: float, positions: Sequence[float], effort: Sequence[float]
    ) -> bool:
        """One ``hands/{side}/joint_states`` message: 24 angles (HAND_JOINTS order) and the limit
        flags in ``effort`` (-1, 0, +1; empty: none flagged)."""
        try:
            if side not in ("left", "right"):
                raise SimInputError(f"side {side!r}")
            q = _finite(positions, NUM_HAND_JOINTS, f"{side} retargeted joints")
            flags = (
                _finite(effort, NUM_HAND_JOINTS, f"{side} limit flags")
                if len(effort)
                else [0.0] * NUM_HAND_JOINTS
            )
            if any(f not in (-1.0, 0.0, 1.0) for f in flags):
                raise SimInputError(f"{side} limit flags: values other than -1, 0, 1")
        except (SimInputError, TypeError, ValueError) as exc:
            self._refuse("retarget", exc)
            return False
        with self._lock:
            self._retarget[side] = {"q": q, "limits": [int(f) for f in flags]}
            self._retarget_stamp = max(self._retarget_stamp, float(stamp))
            self._retarget_seq += 1
        return True

    # --- from a page's sender (asyncio thread) -------------------------------------------------------
    def pending(self, cursor: SimCursor) -> list[str]:
        """The JSON messages ``cursor`` has not been sent yet, oldest kind first (view, notes, frame,
        then with ``cursor.overlay`` the hand view and the retargeted hands), and the cursor moved
        past them."""
        out: list[str] = []
        with self._lock:
            if self._view is not None and cursor.view_seq != self._view_seq:
                out.append(self._view)
                cursor.view_seq = self._view_seq
            if cursor.note_seq < self._note_seq:
                first = self._notes[0][0] if self._notes else self._note_seq + 1
                missed = max(0, first - cursor.note_seq - 1)
                batch = [n for seq, n in self._notes if seq > cursor.note_seq]
                out.append(json.dumps({"type": "notes", "notes": batch, "missed": missed}))
                cursor.note_seq = self._note_seq
            if cursor.frame_seq != self._frame_seq and len(self._hands) == 2:
                out.append(json.dumps({
                    "type": "sim", "stamp": self._stamp, "left": self._hands["left"],
                    "right": self._hands["right"], "keys": self._keys, "active": self._active,
                    "keys_stamp": self._keys_stamp,  # the stamp of the piano/keys message they came in
                }))  # fmt: skip
                cursor.frame_seq = self._frame_seq
            if cursor.overlay and self._hand_view is not None and cursor.hand_view_seq != self._hand_view_seq:
                out.append(self._hand_view)
                cursor.hand_view_seq = self._hand_view_seq
            if cursor.overlay and cursor.retarget_seq != self._retarget_seq:
                out.append(json.dumps({
                    "type": "retarget", "stamp": self._retarget_stamp,
                    "left": self._retarget.get("left"), "right": self._retarget.get("right"),
                }))  # fmt: skip
                cursor.retarget_seq = self._retarget_seq
        return out

    def cursor(self) -> SimCursor:
        """A new page's cursor: it gets the current view and frame, and notes from now on."""
        with self._lock:
            return SimCursor(note_seq=self._note_seq)
