"""Fill numba's cache ahead of time, so that no first use waits for a compilation.

``./run setup`` runs ``python -m napari_mems_kin.precompile`` after installing: every compiled
kernel of detection and fitting (each threshold mode, estimator and PSF, calibrated and not)
runs once on a tiny simulated stack, the registration's on a few points (else the live mode's
first update would wait about 1.4 s), the statistics' ARMA(1, 1) grid and the jitter's smoothing
spline on short series, and numba writes its machine code to its cache (``cache=True``); napari's own compiled shape
triangulation is filled the same way. A cold cache costs a GUI's first preview about 15 s, during
which numba's compiler holds the GIL and the window stalls; with the cache filled, the first
preview takes about a second and the window never stalls for more than 0.5 s
(``benchmarks/bench_preview.py``).
"""

from __future__ import annotations

import itertools
import time


def precompile() -> float:
    """Run every kernel once; returns the seconds it took."""
    import numpy as np

    from .kinematics.hac import long_run
    from .kinematics.registration import register
    from .kinematics.smoothing import smoothing_spline_fit
    from .localization.localizer import localize
    from .simulation.simulator import simulate

    started = time.perf_counter()
    stack, _ = simulate("small", n_positions=2, seed=0)
    variants = itertools.product(("local", "global"), ("lsq", "wlsq", "mle"), ("gaussian", "integrated"))
    for threshold, estimator, psf in variants:
        for calibration in ({}, {"camera_offset_adu": 10.0, "camera_gain_adu_per_photon": 2.0}):
            localize(stack, pixel_size_nm=46.82, threshold=threshold, estimator=estimator, psf=psf, **calibration)
    register(np.random.default_rng(0).normal(size=(4, 3, 2)) * 1000.0)  # the ICP kernel of every frame's pose
    long_run(np.random.default_rng(0).normal(size=40))  # the ARMA(1, 1) fit's grid of the statistics
    smoothing_spline_fit(np.arange(8.0), np.random.default_rng(0).normal(size=8))  # the stage's jitter
    try:  # napari's compiled triangulation, for the plugin's Shapes layers as a viewer slices them
        from napari.components import ViewerModel

        viewer = ViewerModel()
        viewer.add_image(np.zeros((3, 16, 16)))
        for ndim in (2, 3):  # the preview's ROIs are 2-D; the selection has the stack's time axis
            layer = viewer.add_shapes(ndim=ndim, edge_color="cyan", face_color="transparent", edge_width=1)
            corner = [1.0] * (ndim - 2)

            def box(y0, x0, y1, x1, corner=corner):
                return np.array([[*corner, y0, x0], [*corner, y0, x1], [*corner, y1, x1], [*corner, y1, x0]])

            layer.add_rectangles([box(1.0, 1.0, 5.0, 6.0)])
            layer.add_polygons([np.array([[*corner, 0.0, 0.0], [*corner, 4.0, 1.0], [*corner, 3.0, 5.0]])])
            viewer.dims.set_current_step(0, 1)
            layer.data = []
            layer.add_rectangles(
                [box(2.0, 2.0, 6.0, 7.0)], edge_color="yellow", face_color="transparent", edge_width=0.5
            )
    except ImportError:
        pass
    return time.perf_counter() - started


def main() -> None:
    seconds = precompile()
    print(f"napari-mems-kin: numba's cache filled in {seconds:.1f} s")


if __name__ == "__main__":
    main()
