"""Memory and disk, estimated before they are allocated: a truth or a stack that would not fit is
refused before it is drawn or rendered.
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

from ..errors import InputError
from ..io.files import available_memory_bytes, format_bytes
from .parameters import SimulationParameters
from .render import stack_dtype, stack_shape
from .scene import SimulationTruth

__all__ = [
    "RENDER_BYTES_PER_PIXEL",
    "TRUTH_BYTES_PER_PARTICLE_FRAME",
    "check_stack_fits",
    "check_truth_fits",
    "stack_bytes",
    "truth_bytes",
]

#: Bytes the truth takes per particle and frame at its peak (its arrays and tables: about 200
#: measured) and when written (about 130 of CSV text), with room to spare.
TRUTH_BYTES_PER_PARTICLE_FRAME = 512
#: Bytes one frame takes per pixel while it is rendered (float64 expected counts, their copy,
#: the Poisson draw and the signal), times 3 for RGB.
RENDER_BYTES_PER_PIXEL = 32


def _refuse_above(needed: float, limit: int | None, what: str, where: str, fix: str) -> None:
    if limit is not None and needed > limit:
        raise InputError(
            f"{what} needs about {format_bytes(needed, decimal=True)} of {where}, more than the "
            f"{format_bytes(limit, decimal=True)} available; {fix}"
        )


def truth_bytes(p: SimulationParameters) -> int:
    """An upper estimate of the memory the truth of ``p`` takes, bytes."""
    return p.n_frames * (p.n_particles + p.n_reference + 1) * TRUTH_BYTES_PER_PARTICLE_FRAME


def stack_bytes(truth: SimulationTruth) -> int:
    """The rendered stack's size, bytes."""
    return math.prod(stack_shape(truth)) * stack_dtype(truth.parameters).itemsize


def check_truth_fits(p: SimulationParameters) -> None:
    """Refuse, before anything is drawn, a truth larger than the memory available."""
    _refuse_above(
        truth_bytes(p),
        available_memory_bytes(),
        f"the truth of {p.n_positions} positions x {p.frames_per_position} frames of "
        f"{p.n_particles + p.n_reference} particles",
        "memory",
        "simulate fewer positions or particles",
    )


def check_stack_fits(truth: SimulationTruth, out_dir: str | os.PathLike | None = None) -> None:
    """Refuse a stack that will not fit: in memory (``out_dir`` None: :func:`simulate` holds the
    whole stack) or on the disk of ``out_dir`` (:func:`write_simulation` streams frames, so only
    a few frames are in memory at once).
    """
    shape = "x".join(str(v) for v in stack_shape(truth))
    what = f"the {shape} px stack ({stack_dtype(truth.parameters).name})"
    fix = "simulate fewer positions, a smaller field (field_shape_px) or a coarser pixel (pixel_size_nm)"
    height, width = truth.field_shape_px
    frame = height * width * RENDER_BYTES_PER_PIXEL * (3 if truth.parameters.rgb else 1)
    if out_dir is None:
        _refuse_above(
            stack_bytes(truth) + frame,
            available_memory_bytes(),
            what,
            "memory",
            fix + ", or write it to disk frame by frame (write_simulation, the CLI's simulate)",
        )
        return
    _refuse_above(frame, available_memory_bytes(), f"rendering one {height}x{width} px frame", "memory", fix)
    folder = Path(out_dir).absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        free = None
    _refuse_above(stack_bytes(truth), free, what, f"disk in {folder}", fix)
