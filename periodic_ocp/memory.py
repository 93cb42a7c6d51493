"""Memory checks before large allocations: what the machine has, and a refusal that names the need.

``available_bytes()`` reads ``MemAvailable`` from ``/proc/meminfo`` (else ``os.sysconf``'s available
pages); the environment variable ``PERIODIC_OCP_MEMORY_LIMIT`` (bytes, suffixes K, M, G allowed)
caps it, which tests and shared machines use. ``require_memory`` raises an
:class:`~periodic_ocp.errors.InputError` naming the field, the needed and available bytes and the
fix, before any of the work starts.
"""

from __future__ import annotations

import os
from typing import Optional

from .errors import InputError

LIMIT_ENV = "PERIODIC_OCP_MEMORY_LIMIT"
_SUFFIX = {"K": 1024, "M": 1024 ** 2, "G": 1024 ** 3}


def _system_available() -> Optional[int]:
    """Bytes the system can still give (MemAvailable, else available pages), or None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, AttributeError):
        return None


def _env_limit() -> Optional[int]:
    """The cap from ``PERIODIC_OCP_MEMORY_LIMIT`` in bytes, or None when unset."""
    text = os.environ.get(LIMIT_ENV, "").strip()
    if not text:
        return None
    scale = _SUFFIX.get(text[-1].upper(), 1)
    number = text[:-1] if text[-1].upper() in _SUFFIX else text
    try:
        value = float(number) * scale
    except ValueError:
        raise InputError(LIMIT_ENV, f"must be a number of bytes (suffix K, M or G allowed), got {text!r}") from None
    if not value > 0:
        raise InputError(LIMIT_ENV, f"must be positive, got {text!r}")
    return int(value)


def available_bytes() -> Optional[int]:
    """Bytes available to this process: the system's available memory, capped by the environment
    variable ``PERIODIC_OCP_MEMORY_LIMIT``; None when neither is known."""
    values = [v for v in (_system_available(), _env_limit()) if v is not None]
    return min(values) if values else None


def format_bytes(count: float) -> str:
    """``count`` bytes in a readable unit, e.g. ``'1.50 GB'`` (powers of 1024)."""
    for unit in ("B", "KB", "MB", "GB"):
        if abs(count) < 1024 or unit == "GB":
            return f"{count:.0f} {unit}" if unit == "B" else f"{count:.2f} {unit}"
        count /= 1024
    return f"{count:.2f} GB"


def memory_shortfall(needed: float, what: str, fix: str) -> Optional[str]:
    """The refusal's message when ``needed`` bytes exceed what is available, else None (also when
    availability is unknown: nothing to compare with). ``what`` says what needs the memory;
    ``fix`` says how to need less. For a caller whose refusal is not an ``InputError`` (a result
    file's is a ``ResultFileError``); the others use :func:`require_memory`."""
    have = available_bytes()
    if have is not None and needed > have:
        return (f"{what} needs about {format_bytes(needed)} ({int(needed)} bytes) but "
                f"{format_bytes(have)} ({have} bytes) is available; {fix}")
    return None


def require_memory(field: str, needed: float, what: str, fix: str) -> None:
    """Raise ``InputError(field, ...)`` when ``needed`` bytes exceed what is available.

    ``what`` says what needs the memory; ``fix`` says how to need less. Unknown availability
    passes (nothing to compare with).
    """
    message = memory_shortfall(needed, what, fix)
    if message is not None:
        raise InputError(field, message)
