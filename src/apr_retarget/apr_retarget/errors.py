"""Exceptions of the retargeting package: each names the bad input and how to fix it."""

from __future__ import annotations


class RetargetInputError(ValueError):
    """A skeleton array has the wrong shape, side or non-finite values."""


class InvalidFrameError(RetargetInputError):
    """A frame is untracked or misses a joint the retargeter needs (not to be retargeted)."""
