"""Ctrl-C on the command line: taken between batches of work, never inside a compiled kernel.

A KeyboardInterrupt raised while a numba kernel returns its result becomes ``SystemError:
CPUDispatcher(...) returned a result with an exception set``. While the command line's handler is
installed (:func:`sigint_handler`), a Ctrl-C that arrives inside a :func:`deferred` block (the
loops that call kernels frame after frame) only sets a flag, and :func:`check` raises the
KeyboardInterrupt at the next frame or batch; elsewhere it raises at once. A second Ctrl-C while
one is pending raises at once. Without the handler (the napari widgets, the API) nothing changes.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_state = {"installed": False, "deferring": 0, "pending": False, "received": False}


def _handler(signum, frame) -> None:
    _state["received"] = True
    if _state["deferring"] and not _state["pending"]:
        _state["pending"] = True  # raised by check() between frames or batches
        return
    raise KeyboardInterrupt


@contextmanager
def sigint_handler() -> Iterator[None]:
    """Take Ctrl-C through this module while the block runs (in the main thread only)."""
    if threading.current_thread() is not threading.main_thread() or _state["installed"]:
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler)
    _state.update(installed=True, deferring=0, pending=False, received=False)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _state.update(installed=False, deferring=0, pending=False)


def received() -> bool:
    """Whether a Ctrl-C arrived since :func:`sigint_handler` was entered (even one that some
    library caught and turned into another exception)."""
    return bool(_state["received"])


def check() -> None:
    """Raise the KeyboardInterrupt of a Ctrl-C held back by :func:`deferred`, if one is pending."""
    if _state["pending"]:
        _state["pending"] = False
        raise KeyboardInterrupt


@contextmanager
def deferred() -> Iterator[None]:
    """Hold a Ctrl-C back while the block runs; the block calls :func:`check` between its steps,
    and a Ctrl-C still pending at its end is raised there."""
    _state["deferring"] += 1
    try:
        yield
    finally:
        _state["deferring"] -= 1
    check()
