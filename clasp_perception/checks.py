"""Checks of user-given values shared by the config dataclasses and the CLI: each raises a
ClaspError naming the option or field and the value."""

from __future__ import annotations

import math

from clasp_perception.errors import ClaspError

MAX_SEED = 2**63 - 1
"""Seeds feed numpy (≥ 0) and torch.Generator (< 2**63): [0, MAX_SEED] suits both."""

MEMORY_LIMIT = 8 * 2**30
"""The largest single allocation (bytes) a command asks for before refusing: a third of this
project's reference machine's 24 GiB, so that a typo does not exhaust memory."""


def seed(value, name: str = "--seed") -> int:
    """``value`` if it is an integer in [0, MAX_SEED]."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise ClaspError(f"{name} must be an integer from 0 to 2**63 - 1, got {value!r}")
    return value


def count(value, name: str, minimum: int = 1) -> int:
    """``value`` if it is an integer ≥ ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ClaspError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ClaspError(f"{name} must be at least {minimum}, got {value}")
    return value


def non_negative(value, name: str, maximum: float = math.inf) -> float:
    """``value`` if it is a finite number in [0, maximum]."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= maximum:
        raise ClaspError(f"{name} must be a number from 0 to {maximum:g}, got {value!r}")
    return float(value)


def memory(n_bytes: float, what: str) -> None:
    """Refuse a request whose estimated footprint ``n_bytes`` exceeds MEMORY_LIMIT, giving both
    figures (``what`` names the option and value that asked for it)."""
    if n_bytes > MEMORY_LIMIT:
        raise ClaspError(
            f"{what} needs about {n_bytes / 2**30:,.1f} GiB, more than the {MEMORY_LIMIT / 2**30:.0f} GiB "
            "one command may take: ask for less"
        )
