"""Token-bucket rate limiting and counted, rate-limited warnings: the flood defences of every node
that takes messages from elsewhere (quest_bridge's packets, policy_server's requests)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field


@dataclass
class TokenBucket:
    """Allow ``rate`` events per second on average with bursts of up to ``burst`` events."""

    rate: float
    burst: float
    tokens: float = field(init=False)
    last: float | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if self.rate <= 0 or self.burst < 1:
            raise ValueError(f"TokenBucket needs rate > 0 and burst >= 1, got {self.rate}, {self.burst}")
        self.tokens = self.burst

    def allow(self, now: float) -> bool:
        """Take one token if available at time ``now`` (seconds, monotonic)."""
        if self.last is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


@dataclass
class DropCounter:
    """Counts dropped frames per kind and says when a warning for a kind may be logged again."""

    interval: float = 2.0
    """At most one warning per kind per this many seconds."""
    counts: Counter = field(default_factory=Counter)
    _last_warn: dict[str, float] = field(default_factory=dict)
    _since_warn: Counter = field(default_factory=Counter)

    def drop(self, kind: str, now: float) -> int | None:
        """Count one drop; returns how many of ``kind`` were dropped since the last warning when a
        warning is due now, else None."""
        self.counts[kind] += 1
        self._since_warn[kind] += 1
        last = self._last_warn.get(kind)
        if last is not None and now - last < self.interval:
            return None
        self._last_warn[kind] = now
        n, self._since_warn[kind] = self._since_warn[kind], 0
        return n
