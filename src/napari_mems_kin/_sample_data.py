"""napari sample data: a simulated scratch drive (the ``small`` preset)."""

from __future__ import annotations

from .simulation.simulator import simulate


def make_scratch_drive_sample():
    """The ``small`` preset: 6 particles, 40 positions x 2 frames, the paper's optics.

    Returns one image layer, scaled in nm, whose metadata holds the ground-truth tables.
    """
    stack, truth = simulate("small")
    pitch = truth.parameters.pixel_size_nm
    kwargs = {
        "name": "Simulated scratch drive",
        "scale": (1.0, pitch, pitch),
        "metadata": {"pixel_size_nm": pitch, "truth": truth},
        "contrast_limits": (0, float(stack.max())),
    }
    return [(stack, kwargs, "image")]
