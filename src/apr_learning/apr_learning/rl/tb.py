"""TensorBoard scalar logger (``charts/…``, ``losses/…``) that survives resume and kill -9."""

from __future__ import annotations

from pathlib import Path

from torch.utils.tensorboard import SummaryWriter


class Logger:
    """Thin SummaryWriter wrapper: one call per iteration, flushed so a killed run keeps its curves.

    ``purge_step`` (on resume) drops events a killed run wrote past its last checkpoint, so the
    resumed curves do not overlap stale points.
    """

    def __init__(self, log_dir: str | Path, purge_step: int | None = None) -> None:
        self.writer = SummaryWriter(str(log_dir), purge_step=purge_step, flush_secs=10)

    def log(self, scalars: dict[str, float], step: int) -> None:
        """Write every scalar at ``step`` (environment steps) and flush."""
        for k, v in scalars.items():
            self.writer.add_scalar(k, float(v), step)
        self.writer.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        self.writer.close()
