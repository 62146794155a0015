"""hand_mirror's loop: control ticks paced to the wall clock (physics at the model's 5 ms timestep),
or with ``pace:=input`` to the inputs' capture stamps (a tick runs once the retargeted joint states
reach past it, so a replay gives the same performance however busy the machine); key events to
``piano/notes`` and the performance sound, state at ``publish_hz``, status lines while it waits, and
the run's statistics (real-time factor, busy fraction, input age) at exit.
The node itself (parameters, subscriptions, calibration, publishing) is ``apr_sim.serve.hand_mirror``.
"""

from __future__ import annotations

import gc
import json
import select
import sys
import time
from pathlib import Path
from typing import Any, Final

import numpy as np
from rclpy.executors import SingleThreadedExecutor

from apr_sim.media.performance_sound import PerformanceSound
from apr_sim.serve.sim_messages import KEY_NAMES

STATUS_EVERY_S: Final[float] = 5.0
LATE_RESYNC_S: Final[float] = 0.1  # further behind than this: drop the lost time, count a resync
VIEWER_DT: Final[float] = 1 / 60  # viewer refresh period (s)
INPUT_WAIT_S: Final[float] = 0.02  # pace:=input: longest wait for the next input before the checks below


def percentile_ms(values: list[float], q: float) -> float | None:
    """The ``q``-th percentile of ``values`` (s) in ms, or None without values."""
    return float(np.percentile(np.asarray(values) * 1e3, q)) if values else None


def _enter_pressed() -> bool:
    """Whether a line was typed on an interactive stdin (non-blocking)."""
    try:
        if not sys.stdin.isatty() or not select.select([sys.stdin], [], [], 0)[0]:
            return False
        sys.stdin.readline()
        return True
    except (OSError, ValueError):
        return False


def _checks_and_status(node: Any, now: float, log: Any, state: dict) -> None:
    """Twice a second (wall time): publishers found, Enter to recalibrate, and every STATUS_EVERY_S
    what the mirror still waits for."""
    if now - state["last_check"] <= 0.5:
        return
    state["last_check"] = now
    node.check_publishers()
    if _enter_pressed():
        node.recalibrate("Enter")
    waiting = node.waiting_for()
    if (node.calibration is None or waiting) and now - state["last_status"] > STATUS_EVERY_S:
        state["last_status"] = now
        if waiting:
            log.info("waiting for: " + "; ".join(waiting))


def run(node: Any, stop: list[bool]) -> dict:
    """Pace ``node``'s ticks (a ``hand_mirror.HandMirror``; not imported here, which imports this)
    to the wall clock, or with ``pace:=input`` to its inputs' stamps, until ``stop`` or
    ``max_seconds``; returns the run's stats."""
    p, log = node.p, node.get_logger()
    if p["executor"] == "events":  # rclpy's C++ executor: a fraction of the Python one's cost a callback
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    name = str(p["name"]) or time.strftime("mirror-%Y%m%d-%H%M%S")
    sound = PerformanceSound(
        Path(str(p["out"])) / name, str(p["audio"]), str(p["audio_driver"]), str(p["soundfont"]),
        int(p["velocity"]), log,
    )  # fmt: skip
    max_s = float(p["max_seconds"])
    publish_every = max(1, round(1.0 / (float(p["publish_hz"]) * node.dt)))
    log.info(
        f"mirror up: physics {1 / node.model.opt.timestep:.0f} Hz, control {1 / node.dt:.0f} Hz, "
        f"scale {p['scale']}; waiting for both hands on {', '.join(node.input_topics)} under "
        f"{node.get_namespace()}. Then rest both hands as on the keys and hold still to calibrate."
    )
    viewer = None
    if p["viewer"]:
        from apr_sim.media.viewer import PassiveViewer

        viewer = PassiveViewer(node.model, node.data)  # main() checked the display
        log.info("viewer open: watch the sim hands there (closing it stops the mirror)")
    sync_every = max(1, round(VIEWER_DT / node.dt))
    active = np.zeros(len(KEY_NAMES), dtype=bool)
    ticks = late = 0
    busy = 0.0
    worst = {"tick_ms": 0.0, "late_ms": 0.0, "late_at_s": 0.0}  # where a late tick's time went
    origin: float | None = None  # sim time of the first calibration
    t0 = next_tick = last_tick_end = time.monotonic()
    cpu0 = time.process_time()
    state = {"last_status": t0 - STATUS_EVERY_S, "last_check": t0 - STATUS_EVERY_S}
    # Everything made so far (MuJoCo, rclpy, the model) lives as long as the process: out of the
    # collector's reach, a full collection takes ~0 ms instead of 20-60 ms inside a control tick.
    gc.collect()
    gc.freeze()
    summary: dict = {}
    try:
        while not stop[0] and (max_s < 0 or time.monotonic() - t0 < max_s):
            if viewer is not None and ticks % sync_every == 0:
                if not viewer.running():
                    log.info("viewer window closed: stopping")
                    break
                viewer.sync()
            now = time.monotonic()
            if node.input_paced:
                if not node.input_tick_due():
                    executor.spin_once(timeout_sec=INPUT_WAIT_S)
                    if not node.input_tick_due():
                        _checks_and_status(node, now, log, state)
                    continue
                node.advance_clock()
            elif now < next_tick:
                executor.spin_once(timeout_sec=next_tick - now)
                continue
            w0 = time.perf_counter()
            if not node.input_paced and 1e3 * (now - next_tick) > worst["late_ms"]:  # started late
                worst["late_ms"], worst["late_at_s"] = 1e3 * (now - next_tick), ticks * node.dt
            node.apply_inputs()
            active, events = node.step_physics(active)
            ticks += 1
            sim_t = ticks * node.dt
            if origin is None and node.calibration is not None:
                origin = sim_t  # the performance (and its MIDI file) starts at the first calibration
            if events:
                node.publish_notes(events, int(p["velocity"]))
                sound.events(events, sim_t - (origin or 0.0))
            if ticks % publish_every == 0:
                node.publish_state(active)
            busy += time.perf_counter() - w0
            worst["tick_ms"] = max(worst["tick_ms"], 1e3 * (time.perf_counter() - w0))
            last_tick_end = time.monotonic()
            sound.flush(sim_t - (origin or 0.0), float(p["midi_flush_s"]))
            next_tick += node.dt
            if not node.input_paced and time.monotonic() - next_tick > LATE_RESYNC_S:
                next_tick, late = time.monotonic(), late + 1  # behind: drop the lost time, no burst
            _checks_and_status(node, now, log, state)
    finally:
        wall = time.monotonic() - t0
        paced_wall = last_tick_end - t0  # the sim is a tick ahead of the wall clock at each tick's end
        sim_t = ticks * node.dt
        try:
            summary = sound.close(max(0.0, sim_t - (origin or 0.0)))
        finally:
            if viewer is not None:
                viewer.close()
            executor.remove_node(node)
        summary.update(
            sim_seconds=sim_t,
            wall_seconds=wall,
            real_time_factor=sim_t / paced_wall if paced_wall > 0 else None,
            busy_fraction=busy / wall if wall > 0 else None,
            cpu_fraction=(time.process_time() - cpu0) / wall if wall > 0 else None,  # all threads
            capacity=sim_t / busy if busy > 0 else None,
            ticks=ticks,
            late_resyncs=late,
            longest_tick_ms=worst["tick_ms"],  # one tick's own work
            latest_start_ms=worst["late_ms"],  # how late a tick began (the machine or a callback)
            latest_start_at_s=worst["late_at_s"],
            holds=node.holds,
            calibrated=node.calibration is not None,
            input_age_ms_p50=percentile_ms(node.input_age, 50),
            input_age_ms_p95=percentile_ms(node.input_age, 95),
            **node.counts,
        )
        log.info(
            f"stopped: {sim_t:.2f} s of sim in {wall:.2f} s (real-time factor "
            f"{summary['real_time_factor'] or 0:.3f}, busy {100 * (summary['busy_fraction'] or 0):.0f}%), "
            f"{summary['notes']} notes -> {summary['midi']}"
            + (f" + {summary['wav']}" if summary.get("wav") else "")
            + f"; holds {node.holds}"
        )
        if p["stats_file"]:
            Path(str(p["stats_file"])).write_text(json.dumps(summary, indent=1))
    return summary
