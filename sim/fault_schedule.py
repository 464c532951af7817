"""When a simulated robot's faults happen: ``--fault kind[:arg][@seconds]``, for the mock robot and
the simulated Spot alike (each knows its own kinds)."""

from __future__ import annotations

from configs.errors import UserError


def parse_fault(text: str) -> tuple[float, str]:
    """``kind[:arg][@seconds]`` -> (seconds after start, spec)."""
    spec, _, at = text.partition("@")
    try:
        seconds = float(at or 0.0)
    except ValueError:
        raise UserError(f"--fault {text!r}: the time after @ must be seconds") from None
    if not 0 <= seconds <= 86_400:
        raise UserError(f"--fault {text!r}: the time after @ must be seconds in [0, 86400]")
    return seconds, spec
