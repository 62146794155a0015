"""StopOnSignal: SIGTERM / Ctrl-C ask a training loop to stop at a safe point instead of killing it."""

from __future__ import annotations

import signal
from types import FrameType


class StopOnSignal:
    """Context manager; calling it says whether SIGTERM or SIGINT arrived. The loop then finishes
    or abandons the current iteration, checkpoints and returns; the old handlers come back on exit."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, object] = {}

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.requested = True

    def __call__(self) -> bool:
        return self.requested

    def __enter__(self) -> StopOnSignal:
        self._old = {s: signal.signal(s, self._on_signal) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._old.items():
            signal.signal(s, handler)
