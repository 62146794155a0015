"""Automatic fingering: assigns each note to a hand and a finger (Hungarian assignment per chord).

Per hand, an *anchor* (the middle finger's y along the keyboard) places the five fingers at their
natural spacing. Each chord (notes starting on the same control step) is scored at candidate
anchors that put some finger exactly on one of its keys, with the finger↔key assignment solved by
``scipy.optimize.linear_sum_assignment`` (cost: squared distance of a finger's natural position to
the key) — the RP1M-style optimal-transport fingering. Dynamic programming over the candidates
picks the anchor sequence with the least assignment + hand-travel cost; the final assignment at
the chosen anchors also keeps fingers that still hold earlier notes out of the way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from apr_hand.spec import FINGERS, SIDES
from scipy.optimize import linear_sum_assignment

from apr_sim.world.piano_geometry import KEY_CENTERS, NUM_KEYS, WHITE_KEY_PITCH

NUM_FINGERS: Final[int] = len(FINGERS)
# Natural y offset of thumb..little from the middle finger, in white-key pitches, right hand
# (the right thumb is on the low-pitch, −y side). The left hand is mirrored.
FINGER_SPREAD: Final[np.ndarray] = np.array([-2.2, -1.0, 0.0, 1.0, 2.0]) * WHITE_KEY_PITCH
HAND_SIGN: Final[dict[str, float]] = {"left": -1.0, "right": 1.0}
# Keys below middle C (MIDI 60 = key 39) go to the left hand when a note names no hand.
SPLIT_KEY: Final[int] = 39
MOVE_COST: Final[float] = 0.03  # per mm of hand travel; a finger 1 cm off its key costs 0.1
# Per hand shift: travel cost alone is path-independent (a scale would shift the hand every note);
# this makes the hand stay put and play from one position as long as it can, like a pianist.
SHIFT_COST: Final[float] = 0.5
# Small preference for the long fingers when several fingerings fit equally well (thumb and little
# finger are the Shadow Hand's weakest at pressing).
FINGER_COST: Final[np.ndarray] = np.array([0.05, 0.0, 0.0, 0.02, 0.05])
HOLD_COST: Final[float] = 100.0  # a finger holding a note may not take another one
MAX_SPAN: Final[float] = 6 * WHITE_KEY_PITCH  # thumb to little finger, stretched
MIN_HAND_GAP: Final[float] = 5 * WHITE_KEY_PITCH  # anchors of left and right stay this far apart


class FingeringError(ValueError):
    """Notes that cannot be fingered (bad key, more simultaneous notes than fingers)."""


@dataclass(frozen=True)
class StepNote:
    """A note on the control-step grid: sounds on steps [start, end)."""

    key: int
    start: int
    end: int
    hand: str | None = None


def finger_offsets(side: str) -> np.ndarray:
    """y offsets (5,) of thumb..little from the anchor for one hand."""
    return HAND_SIGN[side] * FINGER_SPREAD


def assign_hands(notes: list[StepNote]) -> list[str]:
    """Hand of every note: its own label, else by pitch around middle C; then ``balance_hands``."""
    out = []
    for n in notes:
        if n.hand in SIDES:
            out.append(n.hand)
        elif n.hand is None:
            out.append("left" if n.key < SPLIT_KEY else "right")
        else:
            raise FingeringError(f"note hand must be 'left', 'right' or None, got {n.hand!r}")
    return balance_hands(notes, out)


def balance_hands(notes: list[StepNote], hands: list[str]) -> list[str]:
    """Move notes a hand cannot reach to the other hand when that one can take them.

    A MIDI track's hand label is a hint: an octave-plus chord in one track (e.g. the Rousseau
    pieces) exceeds a Shadow Hand's span (``MAX_SPAN``). Going through onsets in time, while a hand
    would span more than MAX_SPAN over the notes it holds, its note nearest the other hand (the
    right hand's lowest, the left hand's highest) moves to the other hand, if that hand then stays
    within its span and on its side of the keyboard (left below right).
    """
    out = list(hands)
    order = sorted(range(len(notes)), key=lambda i: (notes[i].start, notes[i].key))
    y = KEY_CENTERS[[n.key for n in notes], 1] if notes else np.zeros(0)
    for pos, i in enumerate(order):
        start = notes[i].start
        held = [j for j in order[: pos + 1] if notes[j].end > start]
        for own in SIDES:
            other = "left" if own == "right" else "right"
            while True:
                mine = [j for j in held if out[j] == own]
                theirs = [j for j in held if out[j] == other]
                if len(mine) < 2 or np.ptp(y[mine]) <= MAX_SPAN:
                    break
                j = min(mine, key=lambda k: y[k]) if own == "right" else max(mine, key=lambda k: y[k])
                ys = y[theirs + [j]]
                fits = np.ptp(ys) <= MAX_SPAN
                own_rest = y[[k for k in mine if k != j]]
                on_side = (y[j] < own_rest.min()) if own == "right" else (y[j] > own_rest.max())
                if not (fits and on_side and len(theirs) < NUM_FINGERS):
                    break
                out[j] = other
    return out


def _chord_cost(
    key_y: np.ndarray, offsets: np.ndarray, anchor: float, busy: np.ndarray
) -> tuple[np.ndarray, float]:
    """Hungarian finger↔key assignment of one chord at a hand anchor: (finger per key, cost)."""
    finger_y = anchor + offsets  # (5,)
    cost = 1e3 * (finger_y[:, None] - key_y[None, :]) ** 2 + HOLD_COST * busy[:, None] + FINGER_COST[:, None]
    rows, cols = linear_sum_assignment(cost)
    fingers = np.empty(len(key_y), dtype=np.int64)
    fingers[cols] = rows
    return fingers, float(cost[rows, cols].sum())


def _viterbi_anchors(chords_y: list[np.ndarray], offsets: np.ndarray) -> list[float]:
    """Hand anchors minimising Σ chord costs + Σ (MOVE_COST · |Δ anchor| + SHIFT_COST) over the piece.

    Candidate anchors of a chord put some finger exactly on one of its keys (or of its neighbour
    chords' keys); dynamic programming
    over the candidates gives the hand its lookahead (thumb on C for C-D-E-F-G, not middle on C).
    """
    idle = np.zeros(len(offsets))
    exact = [(y[:, None] - offsets[None, :]).ravel() for y in chords_y]
    # A hand may also stay where its previous chord put it, or already sit where the next one needs.
    cands = [np.unique(np.concatenate(exact[max(i - 1, 0) : i + 2])) for i in range(len(exact))]
    unary = [
        np.array([_chord_cost(y, offsets, a, idle)[1] for a in c])
        for y, c in zip(chords_y, cands, strict=True)
    ]
    total, back = unary[0], []
    for c_prev, c, u in zip(cands, cands[1:], unary[1:], strict=False):
        move = np.abs(c[:, None] - c_prev[None, :])
        trans = total[None, :] + MOVE_COST * 1e3 * move + SHIFT_COST * (move > 1e-3)
        back.append(trans.argmin(axis=1))
        total = u + trans.min(axis=1)
    j = int(total.argmin())
    path = [j]
    for b in reversed(back):
        j = int(b[j])
        path.append(j)
    path.reverse()
    return [float(c[j]) for c, j in zip(cands, path, strict=True)]


def plan_fingering(notes: list[StepNote], num_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Fingering (T, 2, 5) int (key pressed by each finger, or −1) and hand anchors (T, 2) (m).

    The anchor of a hand moves to a new chord's position from the step after its previous chord
    was released (so fingers travel while hovering) and stays put while notes are held.
    """
    fingering = np.full((num_steps, 2, NUM_FINGERS), -1, dtype=np.int64)
    anchors = np.zeros((num_steps, 2))
    hands = assign_hands(notes)
    for n in notes:
        if not 0 <= n.key < NUM_KEYS:
            raise FingeringError(f"note key {n.key} is outside 0..{NUM_KEYS - 1}")
    for h, side in enumerate(SIDES):
        offsets = finger_offsets(side)
        mine = sorted((n for n, s in zip(notes, hands, strict=True) if s == side), key=lambda n: n.start)
        default = 0.25 * HAND_SIGN[side]  # resting anchor when a hand has nothing to play
        chords: list[list[StepNote]] = []
        for n in mine:
            if chords and chords[-1][0].start == n.start:
                chords[-1].append(n)
            else:
                chords.append([n])
        for chord in chords:
            if len(chord) > NUM_FINGERS:
                raise FingeringError(
                    f"{len(chord)} notes start together on the {side} hand at step {chord[0].start}"
                )
        chords_y = [KEY_CENTERS[[n.key for n in chord], 1] for chord in chords]
        chord_anchors = _viterbi_anchors(chords_y, offsets) if chords else []
        free_from = np.zeros(NUM_FINGERS, dtype=np.int64)  # step from which each finger is free
        keyframes: list[tuple[int, float, int]] = []  # (onset step, anchor, release step before)
        last_release = 0
        for chord, key_y, anchor in zip(chords, chords_y, chord_anchors, strict=True):
            start = chord[0].start
            busy = (free_from > start).astype(float)
            fingers, _ = _chord_cost(key_y, offsets, anchor, busy)
            keyframes.append((start, anchor, last_release))
            for n, f in zip(chord, fingers, strict=True):
                end = min(max(n.end, n.start + 1), num_steps)
                # A finger that goes on from one note to the next lifts for one step in between.
                if n.start >= 2 and fingering[n.start - 1, h, f] >= 0 and fingering[n.start - 2, h, f] >= 0:
                    fingering[n.start - 1, h, f] = -1
                fingering[n.start : end, h, f] = n.key
                free_from[f] = max(free_from[f], end)
            last_release = int(free_from.max())
        anchors[:, h] = _anchor_track(keyframes, num_steps, default)
    _separate_hands(anchors)
    return fingering, anchors


def _anchor_track(keyframes: list[tuple[int, float, int]], num_steps: int, default: float) -> np.ndarray:
    """Piecewise-linear anchor: hold each chord's anchor, glide to the next one in the gap before it."""
    track = np.full(num_steps, keyframes[0][1] if keyframes else default)
    for (s0, a0, _), (s1, a1, release) in zip(keyframes, keyframes[1:], strict=False):
        track[s0:s1] = a0
        glide_start = min(max(release, s0 + 1), s1)
        n = s1 - glide_start
        if n > 0:
            track[glide_start:s1] = a0 + (a1 - a0) * (np.arange(1, n + 1) / (n + 1))
    if keyframes:
        track[keyframes[-1][0] :] = keyframes[-1][1]
    return track


def _separate_hands(anchors: np.ndarray) -> None:
    """Push the hands apart symmetrically where their anchors come closer than MIN_HAND_GAP."""
    gap = anchors[:, 1] - anchors[:, 0]
    short = np.maximum(MIN_HAND_GAP - gap, 0.0) / 2
    anchors[:, 0] -= short
    anchors[:, 1] += short
