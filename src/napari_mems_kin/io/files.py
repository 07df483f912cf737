"""Small file utilities: the memory available, byte counts in words, files' SHA-256."""

from __future__ import annotations

import hashlib
import os

__all__ = ["available_memory_bytes", "file_sha256", "format_bytes"]


def available_memory_bytes() -> int | None:
    """Memory this process can still use, in bytes, or None if it cannot be known.

    psutil's "available" (on Linux the kernel's MemAvailable); where psutil is missing, Linux's
    MemAvailable read from ``/proc/meminfo``, else the free physical pages.
    """
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:  # pragma: no cover - psutil comes with distributed
        pass
    try:  # pragma: no cover
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):  # pragma: no cover
        pass
    try:  # pragma: no cover
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return None


def format_bytes(n: float, decimal: bool = False) -> str:
    """``n`` bytes in words: in binary units, e.g. ``4.0 GiB``; ``decimal``, in MB to 3
    significant digits, or in GB from 0.1 GB on (``0.0717 MB``, ``2.29 GB``)."""
    if decimal:
        return f"{n / 1e9:.3g} GB" if n >= 1e8 else f"{n / 1e6:.3g} MB"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def file_sha256(*paths: str | os.PathLike) -> str:
    """SHA-256 of the bytes of a file (of several, one after the other), read in 4 MiB blocks."""
    digest = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 22), b""):
                digest.update(block)
    return digest.hexdigest()
