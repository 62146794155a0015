"""Fixed-capacity FIFO replay buffer of policy transitions for the APR discriminator."""

from __future__ import annotations

import torch


class ReplayBuffer:
    """Ring buffer of (capacity, dim) float32 rows: add overwrites the oldest, sample is uniform.

    Both hands' transitions are pooled (each row is one hand's [Φ(s), Φ(s')]), as the paper pools
    the expert buffer.
    """

    def __init__(self, capacity: int, dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity, self.dim = capacity, dim
        self.data = torch.zeros(capacity, dim, dtype=torch.float32)
        self.pos = 0  # next row to write
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, rows: torch.Tensor) -> None:
        """Append rows (n, dim); if n > capacity only the newest ``capacity`` rows are kept."""
        rows = rows.detach().reshape(-1, self.dim).to(self.data.device, torch.float32)
        if rows.shape[0] >= self.capacity:
            self.data.copy_(rows[-self.capacity :])
            self.pos, self.size = 0, self.capacity
            return
        n = rows.shape[0]
        end = self.pos + n
        if end <= self.capacity:
            self.data[self.pos : end] = rows
        else:
            first = self.capacity - self.pos
            self.data[self.pos :] = rows[:first]
            self.data[: n - first] = rows[first:]
        self.pos = end % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n rows drawn uniformly with replacement from the filled part."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer: add policy transitions first")
        idx = torch.randint(0, self.size, (n,), generator=generator)
        return self.data[idx]

    def contents(self) -> torch.Tensor:
        """Stored rows, oldest first (for tests and inspection)."""
        if self.size < self.capacity:
            return self.data[: self.size].clone()
        return torch.cat([self.data[self.pos :], self.data[: self.pos]])

    def state_dict(self) -> dict:
        """Filled rows oldest-first (compact in checkpoints)."""
        return {"capacity": self.capacity, "dim": self.dim, "rows": self.contents()}

    def load_state_dict(self, state: dict) -> None:
        """Restore from state_dict(); capacity and dim must match."""
        if state["capacity"] != self.capacity or state["dim"] != self.dim:
            raise ValueError(
                f"replay state ({state['capacity']}x{state['dim']}) does not match buffer "
                f"({self.capacity}x{self.dim})"
            )
        self.pos, self.size = 0, 0
        self.data.zero_()
        if state["rows"].shape[0]:
            self.add(state["rows"])
