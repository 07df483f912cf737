"""Ground-truth simulator: what the paper's microscope records of a stepping scratch drive.

Its parts: :mod:`~napari_mems_kin.simulation.parameters` (the fields, their ranges, the presets),
:mod:`~napari_mems_kin.simulation.scene` (geometry and motion, drawn),
:mod:`~napari_mems_kin.simulation.render` (the pixels) and :mod:`~napari_mems_kin.simulation.memory`
(what a truth or a stack needs, checked before it is allocated); here, the truth tables and what
ties them together (:func:`simulate_truth`, :func:`simulate`, :func:`write_simulation`).

The scene
    A rigid constellation of ``n_particles`` fluorescent nanoparticles, placed at random in a
    disk of ``constellation_diameter_nm`` (at least ``min_separation_nm`` apart), rides on the
    actuator; ``n_reference`` stationary particles sit on the substrate, in a band of
    ``reference_band_nm`` below the path on screen (``reference_layout = "band"``) or in a disk
    of ``reference_cluster_diameter_nm`` whose centre is ``reference_distance_nm`` from the
    device's starting centroid, to the right of the heading (below the path for heading 0;
    ``"cluster"``, whose separation relaxes to fit a tight cluster). The particles may be
    unequal: their photons are multiplied by factors spanning ``photon_ratio`` (log-spaced, in a
    random order) and each PSF's sigma by a factor uniform in [1 - ``sigma_spread``,
    1 + ``sigma_spread``].
The motion
    The actuator dwells at ``n_positions`` positions and the camera takes
    ``frames_per_position`` frames at each. Between positions it steps forward along its heading
    by a step drawn from N(``step_mean_nm``, ``step_sd_nm``) (negative draws clipped to 0;
    successive steps correlated as an AR(1) process of coefficient ``step_autocorrelation``,
    the marginal SD kept), and turns by ``curvature_rad_per_mm`` times the step length plus
    N(0, ``rotation_walk_urad``): the orientation random-walks about the curvature's trend, as
    real scratch drives do. Optional transients: at
    ``n_transients`` aperiodic places the step drops to ``transient_depth`` of nominal and
    recovers linearly over ``transient_length_steps`` steps. In each frame the device alone
    also rocks about its centroid by N(0, ``device_rocking_urad``): real motion, in the truth's
    orientation.
The camera frame
    Each frame the whole scene is moved rigidly by the stage: a rotation by
    N(0, ``rotation_jitter_urad``) about the device centroid, then a translation by the
    per-frame jitter N(0, ``jitter_nm``) per axis plus drift (``drift_nm_per_frame`` times the
    frame index plus a random walk of ``drift_random_walk_nm`` per frame). References see the
    same motion, which is what lets them correct it.
The optics and camera
    A Gaussian PSF of ``sigma_nm`` integrated over square pixels of pitch ``pixel_size_nm``
    (erf photon fractions), ``photons`` photons per particle per frame (times
    1 + ``illumination_gradient`` (2 x / W - 1) at its place x in a field W wide),
    ``background_photons`` (the paper's b²) per pixel (times 1 + ``background_gradient``
    (2 y / H - 1) in a field H high), Poisson shot noise, Gaussian read noise,
    ``gain_adu_per_photon``, ``offset_adu``, rounding and clipping at ``bit_depth`` bits. RGB output puts the signal in
    green and background noise alone in red and blue. Bleaching particles lose their photons as
    exp(-(frame - start) / tau) from ``bleach_start_frame`` on.

Coordinates and angles
    The truth follows the contract: pixel centres at integer coordinates, x the column and y the
    row (downwards on screen), ``x_nm = x_px * pixel_size_nm`` (with ``distortion_k1`` or
    ``distortion_k2``, the particles' ``x_px, y_px`` are that point's image, moved along its
    radius about the field's middle as the grid's model has it). Every angle (the heading, the
    curvature's turns, the rocking, the stage's rotation and the truth's ``theta_urad``,
    ``dtheta_urad`` and ``camera_dtheta_urad``) is counter-clockwise as seen on screen, where y
    points down: a positive angle turns a particle right of the centroid upwards, and a heading
    θ moves along (cos θ, -sin θ) in (x_px, y_px), so ``atan2(-dy, dx)``. A negative curvature,
    the paper's -1.91 rad/mm, turns the path clockwise on screen: to the right of its direction
    of travel, downwards for heading 0. The scene is built in coordinates with y up (the math
    convention is then counter-clockwise on screen) from the field's bottom row, and turned into
    the image's coordinates by ``y_px = (height - 1) - y_up_px`` once placed in the field.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..io.ome import write_ome_tiff
from ..io.transactions import atomic_write_text, check_output_folder, folder_transaction, output_lock
from .memory import check_stack_fits, check_truth_fits
from .parameters import SimulationParameters, simulation_parameters
from .render import render_frames, stack_dtype, stack_shape
from .scene import Scene, SimulationTruth, draw_scene

__all__ = ["SIMULATION_FILES", "simulate", "simulate_truth", "write_simulation"]


def _poses_table(scene: Scene) -> pd.DataFrame:
    """The truth's ``poses`` table (see :class:`SimulationTruth`) of a scene drawn."""
    centre_nm, theta_rad = scene.centre_nm, scene.theta_rad
    camera_shift_nm, camera_theta_rad = scene.camera_shift_nm, scene.camera_theta_rad
    return pd.DataFrame(
        {
            "frame": scene.frame,
            "position": scene.position,
            "x_nm": centre_nm[:, 0],
            "y_nm": centre_nm[:, 1],
            "theta_urad": theta_rad * 1e6,
            "camera_dx_nm": camera_shift_nm[:, 0],
            "camera_dy_nm": camera_shift_nm[:, 1],
            "camera_dtheta_urad": camera_theta_rad * 1e6,
            "observed_x_nm": centre_nm[:, 0] + camera_shift_nm[:, 0],
            "observed_y_nm": centre_nm[:, 1] + camera_shift_nm[:, 1],
            "observed_theta_urad": (theta_rad + camera_theta_rad) * 1e6,
        }
    )


def _steps_table(p: SimulationParameters, scene: Scene) -> pd.DataFrame:
    """The truth's ``steps`` table of a scene drawn: differences of successive frames' poses.

    Returns
    -------
    DataFrame, T - 1 rows
        ``along_nm`` is along the straight line from the first to the last pose (along the
        heading if they coincide); ``transient_fraction`` is NaN for rests.
    """
    frame, position, centre_nm, theta_rad = scene.frame, scene.position, scene.centre_nm, scene.theta_rad
    fraction = scene.fraction
    dx = np.diff(centre_nm[:, 0])
    dy = np.diff(centre_nm[:, 1])
    total = centre_nm[-1] - centre_nm[0]
    norm = np.hypot(*total)
    heading = np.array([math.cos(p.heading_rad), -math.sin(p.heading_rad)])  # y down
    direction = total / norm if norm > 0 else heading
    is_step = np.diff(position) > 0
    step_fraction = np.full(p.n_frames - 1, np.nan)
    step_fraction[is_step] = fraction[position[1:][is_step] - 1]
    return pd.DataFrame(
        {
            "interval": np.arange(p.n_frames - 1),
            "frame_a": frame[:-1],
            "frame_b": frame[1:],
            "kind": np.where(is_step, "step", "rest"),
            "dx_nm": dx,
            "dy_nm": dy,
            "distance_nm": np.hypot(dx, dy),
            "along_nm": dx * direction[0] + dy * direction[1],
            "dtheta_urad": np.diff(theta_rad) * 1e6,
            "transient_fraction": step_fraction,
        }
    )


def _particles_table(p: SimulationParameters, scene: Scene) -> pd.DataFrame:
    """The truth's ``particles`` table of a scene drawn: one row per particle per frame, frame-major."""
    frame, all_obs_nm, photons, sigma_nm = scene.frame, scene.observed_nm, scene.photons, scene.sigma_nm
    n_all = p.n_particles + p.n_reference
    roles = np.array(["device"] * p.n_particles + ["reference"] * p.n_reference, dtype=object)
    image_px = all_obs_nm.reshape(-1, 2) / p.pixel_size_nm
    if p.distortion_k1 or p.distortion_k2:
        from ..calibration.lattice import radial_distortion_px

        height, width = scene.field_shape_px
        middle = ((width - 1) / 2.0, (height - 1) / 2.0)
        radius = math.hypot(width, height) / 2.0
        image_px = radial_distortion_px(image_px, middle, radius, p.distortion_k1, p.distortion_k2)
    return pd.DataFrame(
        {
            "frame": np.repeat(frame, n_all),
            "particle": np.tile(np.arange(n_all), p.n_frames),
            "role": np.tile(roles, p.n_frames),
            "x_nm": all_obs_nm[:, :, 0].ravel(),
            "y_nm": all_obs_nm[:, :, 1].ravel(),
            "x_px": image_px[:, 0],
            "y_px": image_px[:, 1],
            "photons": photons.ravel(),
            "sigma_nm": np.tile(sigma_nm, p.n_frames) + p.sigma_trend_nm_per_frame * np.repeat(frame, n_all),
        }
    )


def simulate_truth(params: SimulationParameters) -> SimulationTruth:
    """The scene, motion and camera-frame motion of an experiment, without rendering pixels: the
    scene drawn (:func:`~napari_mems_kin.simulation.scene.draw_scene`) and its truth tables,
    once the memory it takes has been checked.
    """
    p = params
    check_truth_fits(p)
    scene = draw_scene(p)
    return SimulationTruth(
        poses=_poses_table(scene),
        steps=_steps_table(p, scene),
        particles=_particles_table(p, scene),
        transients=scene.transients,
        parameters=p,
        field_shape_px=scene.field_shape_px,
        body_nm=scene.body_nm,
        reference_nm=scene.reference_nm + 0.0,
    )


def simulate(preset: str = "paper", **overrides: Any) -> tuple[np.ndarray, SimulationTruth]:
    """Simulate a stack and its ground truth.

    Parameters
    ----------
    preset
        ``"paper"`` (the paper's experiment, ~0.7 GB) or ``"small"`` (6 particles, 40 positions).
    **overrides
        Any field of :class:`SimulationParameters`, e.g. ``seed=3, jitter_nm=0``.

    Returns
    -------
    stack : ndarray, (T, Y, X) or (T, Y, X, 3), uint16 (uint8 for bit_depth <= 8)
    truth : SimulationTruth
        ``poses``, ``steps``, ``particles`` and ``transients`` tables (see its docstring).
    """
    truth = simulate_truth(simulation_parameters(preset, **overrides))
    check_stack_fits(truth)
    stack = np.empty(stack_shape(truth), dtype=stack_dtype(truth.parameters))
    for index, frame in enumerate(render_frames(truth)):
        stack[index] = frame
    return stack, truth


SIMULATION_FILES = (
    "stack.ome.tif",
    "truth_poses.csv",
    "truth_steps.csv",
    "truth_particles.csv",
    "truth_transients.csv",
    "truth_parameters.json",
)


def write_simulation(truth: SimulationTruth, out_dir: str | os.PathLike, force: bool = False) -> Path:
    """Render ``truth`` frame by frame into ``out_dir/stack.ome.tif`` and write its tables.

    Writes ``stack.ome.tif`` (pixel size in the OME metadata), ``truth_poses.csv``,
    ``truth_steps.csv``, ``truth_particles.csv``, ``truth_transients.csv`` and
    ``truth_parameters.json``. Frames are streamed to disk, so memory stays at a few frames.

    Raises
    ------
    InputError
        If ``out_dir`` already holds any of these files and ``force`` is false, or another run
        is writing it. The files are written as one transaction (see ``Result.save``).
    """
    out = check_output_folder(out_dir, SIMULATION_FILES, force)
    check_stack_fits(truth, out)
    with output_lock(out):
        check_output_folder(out, SIMULATION_FILES, force)  # again, under the lock: no race
        p = truth.parameters
        with folder_transaction(out, SIMULATION_FILES) as tmp:  # the stack and its truth swapped in together
            write_ome_tiff(
                tmp / "stack.ome.tif", render_frames(truth), stack_shape(truth), stack_dtype(p), p.pixel_size_nm
            )
            for stem, table in truth.tables().items():
                atomic_write_text(tmp / f"{stem}.csv", table.to_csv(index=False))
            meta = {
                "parameters": p.to_dict(),
                "field_shape_px": list(truth.field_shape_px),
                "n_frames": p.n_frames,
                "pixel_size_nm": p.pixel_size_nm,
            }
            atomic_write_text(tmp / "truth_parameters.json", json.dumps(meta, indent=2))
    return out
