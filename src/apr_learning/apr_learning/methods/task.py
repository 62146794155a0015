"""Task only: residual PPO on r^G alone (the paper's ablation without a posture term)."""

from __future__ import annotations

from apr_learning.methods.base import Method


class TaskOnly(Method):
    """r = w_G·r^G: no auxiliary reward, nothing learned besides the policy."""

    name = "task"
    label = "Task only (r^G)"
