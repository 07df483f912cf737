"""Ground-truth simulator: what the paper's microscope records of a stepping scratch drive.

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
    row (downwards on screen), ``x_nm = x_px * pixel_size_nm``. Every angle (the heading, the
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

import dataclasses
import difflib
import json
import math
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.special import erf

from ..errors import InputError
from ..io.transactions import atomic_write_text, check_output_folder, folder_transaction, output_lock
from ..io.ome import write_ome_tiff
from ..config.parameters import Spec

__all__ = [
    "PRESETS",
    "SimulationParameters",
    "SimulationTruth",
    "simulate",
    "simulate_truth",
    "render_frames",
    "simulation_parameters",
    "write_simulation",
]


@dataclass(frozen=True)
class SimulationParameters:
    """Everything that defines a simulated experiment. Lengths in nm, angles as named."""

    # constellation
    n_particles: int = 10
    constellation_diameter_nm: float = 15000.0
    min_separation_nm: float = 1500.0
    n_reference: int = 0
    reference_layout: str = "band"
    """Where the references sit: ``"band"`` beside the path or ``"cluster"`` far from it."""
    reference_band_nm: float = 4000.0
    reference_cluster_diameter_nm: float = 2000.0
    """Diameter of the disk that holds a ``"cluster"`` of references, nm."""
    reference_distance_nm: float = 13000.0
    """From the device's starting centroid to the cluster's centre, to the right of the heading
    (below the path on screen for heading 0), nm."""
    # motion
    n_positions: int = 500
    frames_per_position: int = 2
    step_mean_nm: float = 47.3
    step_sd_nm: float = 10.6
    step_autocorrelation: float = 0.0
    """AR(1) coefficient of successive step sizes (0: independent), -1 < phi < 1."""
    heading_rad: float = 0.0
    """Direction of the first step, counter-clockwise on screen from +x, rad."""
    curvature_rad_per_mm: float = -1.91
    """Turn per path length, counter-clockwise on screen: negative turns right (the paper's)."""
    rotation_walk_urad: float = 0.0
    """SD of each step's turn about the curvature's trend (a random walk of orientation), urad."""
    n_transients: int = 0
    transient_depth: float = 0.35
    transient_length_steps: int = 6
    device_rocking_urad: float = 0.0
    """SD of the device's own turn about its centroid in each frame (real motion: in the truth), urad."""
    # camera-frame motion
    jitter_nm: float = 0.0
    rotation_jitter_urad: float = 0.0
    """SD of the stage's rotation of the whole scene about the device centroid per frame, urad."""
    drift_nm_per_frame: tuple[float, float] = (0.0, 0.0)
    """The stage's linear drift (dx, dy) per frame in the image's coordinates (y down), nm."""
    drift_random_walk_nm: float = 0.0
    # optics
    sigma_nm: float = 160.0
    pixel_size_nm: float = 46.82
    photons: float = 257000.0
    background_photons: float = 15.0
    photon_ratio: float = 1.0
    """Brightest to dimmest particle's photons (log-spaced factors in a random order), >= 1."""
    sigma_spread: float = 0.0
    """Each particle's PSF sigma is ``sigma_nm`` times a factor uniform in [1 - s, 1 + s]."""
    illumination_gradient: float = 0.0
    """Photons times ``1 + g (2 x / W - 1)`` along x of the field (g = 0.3: +-30 %)."""
    background_gradient: float = 0.0
    """Background photons per pixel times ``1 + g (2 y / H - 1)`` along y of the field."""
    # camera
    gain_adu_per_photon: float = 1.0
    offset_adu: float = 0.0
    read_noise_e: float = 0.0
    bit_depth: int = 16
    rgb: bool = False
    # photobleaching
    bleach_particles: tuple[int, ...] = ()
    bleach_start_frame: int | None = None
    bleach_time_constant_frames: float = 10.0
    # field of view: (height, width) in pixels; None sizes it to hold the whole path
    field_shape_px: tuple[int, int] | None = None
    margin_nm: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        """Every field checked against its :data:`SIMULATION_SPECS` entry, then for sense together."""
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, SIMULATION_SPECS[f.name].check(f.name, getattr(self, f.name)))
        _check(self)

    @property
    def n_frames(self) -> int:
        return self.n_positions * self.frames_per_position

    @property
    def margin(self) -> float:
        """Clearance from a particle to the field edge, nm (8 sigma unless set)."""
        return 8.0 * self.sigma_nm if self.margin_nm is None else self.margin_nm

    def to_dict(self) -> dict[str, Any]:
        return {
            name: (list(value) if isinstance(value, tuple) else value)
            for name, value in dataclasses.asdict(self).items()
        }


#: The values of ``SimulationParameters.reference_layout``.
REFERENCE_LAYOUTS = ("band", "cluster")


def _spec(kind: str, low: float | None = None, high: float | None = None, unit: str = "", **extra: Any) -> Spec:
    return Spec(kind, "simulation", "", "", "", "", unit=unit, low=low, high=high, **extra)


#: The kind, unit and physical range of every field of :class:`SimulationParameters`: the same
#: :class:`~napari_mems_kin.config.parameters.Spec` checks as the analysis's parameters (finite, in
#: range, of the right type: no strings for numbers, no bool for a whole number, no null unless
#: optional), whether a value comes from ``simulate(**overrides)``, a flag or ``--set``.
SIMULATION_SPECS: dict[str, Spec] = {
    "n_particles": _spec("int", 1, 10_000),
    "constellation_diameter_nm": _spec("float", 0, 1e7, "nm"),
    "min_separation_nm": _spec("float", 0, 1e6, "nm"),
    "n_reference": _spec("int", 0, 10_000),
    "reference_layout": _spec("choice", choices=REFERENCE_LAYOUTS),
    "reference_band_nm": _spec("float", 0, 1e7, "nm"),
    "reference_cluster_diameter_nm": _spec("float", 0, 1e7, "nm"),
    "reference_distance_nm": _spec("float", 0, 1e7, "nm"),
    "n_positions": _spec("int", 1, 1e9),
    "frames_per_position": _spec("int", 1, 1000),
    "step_mean_nm": _spec("float", 0, 1e6, "nm"),
    "step_sd_nm": _spec("float", 0, 1e6, "nm"),
    "step_autocorrelation": _spec("float", -1, 1, low_open=True, high_open=True),
    "heading_rad": _spec("float", -2 * math.pi, 2 * math.pi, "rad"),
    "curvature_rad_per_mm": _spec("float", -1e4, 1e4, "rad/mm"),
    "rotation_walk_urad": _spec("float", 0, 1e6, "urad"),
    "n_transients": _spec("int", 0, 1e6),
    "transient_depth": _spec("float", 0, 1),
    "transient_length_steps": _spec("int", 1, 1e6),
    "device_rocking_urad": _spec("float", 0, 1e6, "urad"),
    "jitter_nm": _spec("float", 0, 1e6, "nm"),
    "rotation_jitter_urad": _spec("float", 0, 1e6, "urad"),
    "drift_nm_per_frame": _spec("pair", -1e6, 1e6, "nm"),
    "drift_random_walk_nm": _spec("float", 0, 1e6, "nm"),
    "sigma_nm": _spec("float", 1, 1e5, "nm"),
    "pixel_size_nm": _spec("float", 0.1, 1e5, "nm"),
    "photons": _spec("float", 0, 1e12, low_open=True),
    "background_photons": _spec("float", 0, 1e9),
    "photon_ratio": _spec("float", 1, 1e6),
    "sigma_spread": _spec("float", 0, 1, high_open=True),
    "illumination_gradient": _spec("float", -1, 1),
    "background_gradient": _spec("float", -1, 1),
    "gain_adu_per_photon": _spec("float", 0, 1e6, "ADU/photon", low_open=True),
    "offset_adu": _spec("float", -1e6, 1e6, "ADU"),
    "read_noise_e": _spec("float", 0, 1e6, "e-"),
    "bit_depth": _spec("int", 1, 16),
    "rgb": _spec("bool"),
    "bleach_particles": _spec("indices", 0, 20_000),
    "bleach_start_frame": _spec("int", 0, 1e12, optional=True),
    "bleach_time_constant_frames": _spec("float", 0, 1e12, "frames", low_open=True),
    "field_shape_px": _spec("shape", 1, 1e6, "px", optional=True),
    "margin_nm": _spec("float", 0, 1e7, "nm", optional=True),
    "seed": _spec("int", 0, 2**32 - 1),
}

#: Named starting points; ``simulate(preset, **overrides)`` changes any field.
PRESETS: dict[str, dict[str, Any]] = {
    # The paper's optics and constellation; 500 positions x 2 frames; translation jitter so
    # the pooled centroid uncertainty is ~0.9 nm per axis (sqrt(0.89^2 + 0.13^2)) and device
    # rocking so the orientation SD is near the paper's 70.7 urad. The stage does not turn.
    "paper": dict(
        n_particles=10,
        constellation_diameter_nm=15000.0,
        n_positions=500,
        jitter_nm=0.89,
        rotation_jitter_urad=0.0,
        device_rocking_urad=66.0,
        n_transients=3,
    ),
    # Same optics, fewer particles and positions: tests and napari's sample data.
    "small": dict(
        n_particles=6,
        constellation_diameter_nm=8000.0,
        n_positions=40,
        jitter_nm=0.89,
        rotation_jitter_urad=0.0,
        device_rocking_urad=66.0,
        n_transients=0,
    ),
}


def simulation_parameters(preset: str = "paper", **overrides: Any) -> SimulationParameters:
    """Parameters of a preset with some fields changed, checked for sense.

    Raises
    ------
    InputError
        For an unknown preset or field, or a value that makes no physical sense.
    """
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    known = {f.name for f in dataclasses.fields(SimulationParameters)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        near = difflib.get_close_matches(str(unknown[0]), sorted(known), n=1)
        hint = f"did you mean {near[0]!r}?" if near else f"known ones are {', '.join(sorted(known))}"
        raise InputError(f"unknown simulation parameter {unknown[0]!r}; {hint}")
    return SimulationParameters(**{**PRESETS[preset], **overrides})  # checked on construction


def _check(p: SimulationParameters) -> None:
    def need(condition: bool, message: str) -> None:
        if not condition:
            raise InputError(message)

    need(p.n_particles >= 1, f"n_particles = {p.n_particles}: a constellation needs at least 1 particle")
    need(p.n_reference >= 0, f"n_reference = {p.n_reference}: give 0 or more reference particles")
    need(p.photons > 0, f"photons = {p.photons}: the photons per particle must be positive")
    need(p.background_photons >= 0, f"background_photons = {p.background_photons}: must be 0 or more")
    need(p.sigma_nm > 0, f"sigma_nm = {p.sigma_nm}: the PSF width must be positive")
    need(p.pixel_size_nm > 0, f"pixel_size_nm = {p.pixel_size_nm}: the pixel pitch must be positive")
    need(p.constellation_diameter_nm >= 0, "constellation_diameter_nm must be 0 or more")
    need(p.min_separation_nm >= 0, "min_separation_nm must be 0 or more")
    need(p.n_positions >= 1, f"n_positions = {p.n_positions}: simulate at least 1 position")
    need(p.frames_per_position >= 1, "frames_per_position must be at least 1")
    need(p.step_mean_nm >= 0 and p.step_sd_nm >= 0, "step_mean_nm and step_sd_nm must be 0 or more")
    need(-1 < p.step_autocorrelation < 1, "step_autocorrelation is an AR(1) coefficient: between -1 and 1")
    need(p.rotation_walk_urad >= 0, "rotation_walk_urad is a standard deviation: 0 or more")
    need(0 <= p.transient_depth <= 1, "transient_depth is a fraction of the nominal step, 0 to 1")
    need(p.n_transients >= 0, "n_transients must be 0 or more")
    need(p.transient_length_steps >= 1, "transient_length_steps must be at least 1")
    need(
        p.n_transients * (p.transient_length_steps + 2) <= max(p.n_positions - 1, 0),
        f"{p.n_transients} transients of {p.transient_length_steps} steps do not fit in "
        f"{p.n_positions - 1} steps; use fewer or shorter transients or more positions",
    )
    need(p.jitter_nm >= 0 and p.rotation_jitter_urad >= 0 and p.drift_random_walk_nm >= 0
         and p.device_rocking_urad >= 0,
         "jitter, rotation jitter, device rocking and drift random walk are standard deviations: 0 or more")
    need(len(p.drift_nm_per_frame) == 2, "drift_nm_per_frame is a pair (dx, dy)")
    need(p.gain_adu_per_photon > 0, "gain_adu_per_photon must be positive")
    need(p.read_noise_e >= 0, "read_noise_e must be 0 or more")
    need(1 <= p.bit_depth <= 16, f"bit_depth = {p.bit_depth}: choose 1 to 16 bits")
    need(p.bleach_time_constant_frames > 0, "bleach_time_constant_frames must be positive")
    need(
        all(0 <= i < p.n_particles + p.n_reference for i in p.bleach_particles),
        f"bleach_particles {list(p.bleach_particles)}: indices run from 0 to "
        f"{p.n_particles + p.n_reference - 1} (device first, then references)",
    )
    if p.field_shape_px is not None:
        need(len(p.field_shape_px) == 2 and min(p.field_shape_px) >= 1,
             "field_shape_px is (height, width) in pixels, both at least 1")
    _check_particles(p, need)
    _check_references(p, need)


def _check_particles(p: SimulationParameters, need: Any) -> None:
    """The particles' spread of photons and widths, and the field's gradients."""
    need(math.isfinite(p.photon_ratio) and p.photon_ratio >= 1,
         f"photon_ratio = {p.photon_ratio}: the brightest to dimmest particle's photons, 1 or more")
    need(0 <= p.sigma_spread < 1,
         f"sigma_spread = {p.sigma_spread}: a fraction of sigma_nm, 0 <= s < 1 (widths stay positive)")
    for name in ("illumination_gradient", "background_gradient"):
        g = getattr(p, name)
        need(-1 <= g <= 1, f"{name} = {g}: a relative change at the field's edges, -1 to 1 "
                           "(photons stay 0 or more)")


def _check_references(p: SimulationParameters, need: Any) -> None:
    """The references' layout."""
    need(p.reference_layout in REFERENCE_LAYOUTS,
         f"reference_layout = {p.reference_layout!r}: choose one of {', '.join(REFERENCE_LAYOUTS)}")
    need(p.reference_band_nm >= 0, "reference_band_nm must be 0 or more")
    need(p.reference_cluster_diameter_nm >= 0, "reference_cluster_diameter_nm must be 0 or more")
    if p.reference_layout == "cluster" and p.n_reference:
        clearance = (p.constellation_diameter_nm + p.reference_cluster_diameter_nm) / 2
        need(p.reference_distance_nm >= clearance,
             f"reference_distance_nm = {p.reference_distance_nm:g}: the cluster would overlap the "
             f"constellation; give at least {clearance:g} nm (the two disks' radii)")


# ---------------------------------------------------------------------------------------------
# Geometry and motion
# ---------------------------------------------------------------------------------------------


def _place_in_disk(
    rng: np.random.Generator, n: int, diameter_nm: float, min_separation_nm: float,
    centred: bool = True, what: str = "particles", diameter_name: str = "constellation_diameter_nm",
) -> np.ndarray:
    """``n`` points uniform in a disk, pairwise at least ``min_separation_nm`` apart.

    Returns (n, 2) nm relative to the points' centroid (``centred``) or to the disk's centre.
    """
    radius = diameter_nm / 2.0
    for _ in range(50):
        points: list[np.ndarray] = []
        for _ in range(200 * n):
            r = radius * math.sqrt(rng.random())
            phi = 2 * math.pi * rng.random()
            candidate = np.array([r * math.cos(phi), r * math.sin(phi)])
            if all(np.hypot(*(candidate - q)) >= min_separation_nm for q in points):
                points.append(candidate)
                if len(points) == n:
                    out = np.array(points)
                    return out - out.mean(axis=0) if centred else out
    raise InputError(
        f"cannot place {n} {what} at least {min_separation_nm:g} nm apart in a "
        f"{diameter_nm:g} nm disk; lower min_separation_nm or enlarge {diameter_name}"
    )


def _cluster_separation(p: SimulationParameters) -> float:
    """The references' separation in a cluster, nm: ``min_separation_nm`` if they fit.

    A disk of diameter D holds n points about 0.6 D / sqrt(n) apart at random without a long
    search (a covering of at most 0.36 of the disk, well below random packing's 0.55), so a
    tighter cluster relaxes the separation to that: 3 references in 2 um are 693 nm apart.
    """
    n = max(p.n_reference, 1)
    return min(p.min_separation_nm, 0.6 * p.reference_cluster_diameter_nm / math.sqrt(n))


def _place_in_band(
    rng: np.random.Generator, n: int, x_range: tuple[float, float], y_range: tuple[float, float],
    min_separation_nm: float,
) -> np.ndarray:
    """``n`` points uniform in a rectangle, pairwise at least ``min_separation_nm`` apart."""
    points: list[np.ndarray] = []
    for _ in range(1000 * max(n, 1)):
        if len(points) == n:
            break
        candidate = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        if all(np.hypot(*(candidate - q)) >= min_separation_nm for q in points):
            points.append(candidate)
    if len(points) < n:
        raise InputError(
            f"cannot place {n} reference particles {min_separation_nm:g} nm apart beside the "
            "path; use fewer references, a wider reference_band_nm or a smaller min_separation_nm"
        )
    return np.array(points).reshape(n, 2)


def _step_sizes(p: SimulationParameters, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, pd.DataFrame]:
    """Step lengths (nm), their transient multipliers, and the table of planted transients."""
    n_steps = p.n_positions - 1
    if p.step_autocorrelation:  # AR(1) innovations scaled so that the marginal SD is step_sd_nm
        phi = p.step_autocorrelation
        shocks = rng.normal(0.0, p.step_sd_nm, n_steps)
        deviation = np.empty(n_steps)
        for index in range(n_steps):
            deviation[index] = shocks[index] if index == 0 else \
                phi * deviation[index - 1] + math.sqrt(1 - phi**2) * shocks[index]
        nominal = np.clip(p.step_mean_nm + deviation, 0.0, None)
    else:
        nominal = np.clip(rng.normal(p.step_mean_nm, p.step_sd_nm, n_steps), 0.0, None)
    fraction = np.ones(n_steps)
    starts: list[int] = []
    if p.n_transients:
        length = p.transient_length_steps
        # Aperiodic: draw the gaps between transients at random (they sum to the free steps).
        free = n_steps - p.n_transients * (length + 2)
        gaps = rng.multinomial(free, np.full(p.n_transients + 1, 1.0 / (p.n_transients + 1)))
        position = 0
        for k in range(p.n_transients):
            position += gaps[k] + 1
            starts.append(position)
            profile = p.transient_depth + (1 - p.transient_depth) * np.arange(length) / length
            fraction[position : position + length] = profile
            position += length + 1
    transients = pd.DataFrame(
        {
            "start_interval_step": np.array(starts, dtype=int),
            "length_steps": np.full(len(starts), p.transient_length_steps, dtype=int),
            "depth_fraction": np.full(len(starts), p.transient_depth),
        }
    )
    return nominal * fraction, fraction, transients


def _rotation(theta: np.ndarray) -> np.ndarray:
    """Rotation matrices of shape (..., 2, 2) for angles in rad.

    Counter-clockwise in (x, y) with y up, the scene's coordinates: counter-clockwise on screen.
    In the image's coordinates (y down) the same turn is ``_rotation(-theta)``.
    """
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


#: Turns a vector of the scene's coordinates (y up) into the image's (y down), and back.
_FLIP = np.array([1.0, -1.0])


def _to_image(points_nm: np.ndarray, height_px: int, pixel_size_nm: float) -> np.ndarray:
    """Placed points (..., 2) nm, scene coordinates, in the image's coordinates.

    The scene's y is up from the centre of the field's bottom row, the image's y down from the
    centre of its top row: ``y = (height_px - 1) * pixel_size_nm - y_up``; x stays.
    """
    return points_nm * _FLIP + np.array([0.0, (height_px - 1) * pixel_size_nm])


@dataclass
class SimulationTruth:
    """The ground truth of a simulated stack.

    Attributes
    ----------
    poses : DataFrame, one row per frame
        ``frame, position`` (actuator position index), ``x_nm, y_nm`` (device centroid in image
        coordinates without stage motion), ``theta_urad`` (orientation relative to the path's
        start: the path's turns plus the device's rocking),
        ``camera_dx_nm, camera_dy_nm, camera_dtheta_urad`` (the stage motion of that frame:
        jitter plus drift; the rotation is about the device centroid), and
        ``observed_x_nm, observed_y_nm, observed_theta_urad`` (pose plus stage motion: what the
        image shows).
    steps : DataFrame, one row per pair of successive frames
        The columns of the contract's ``steps.csv`` (true values: differences of the poses) and
        ``transient_fraction`` (the step's multiplier, 1 outside transients, NaN for rests).
    particles : DataFrame, one row per particle per frame
        ``frame, particle, role, x_nm, y_nm, x_px, y_px, photons, sigma_nm``: where each PSF is
        drawn, with the photons it has in that frame and its width.
    transients : DataFrame
        ``start_interval_step`` (index of the first affected step), ``length_steps``,
        ``depth_fraction``.
    parameters : SimulationParameters
    field_shape_px : (height, width)
    body_nm : (n_particles, 2) array
        The constellation in its own frame, relative to its centroid, at orientation 0
        (``theta_urad = 0``), nm.
    reference_nm : (n_reference, 2) array
        Where the references sit in the field without stage motion, nm.
    """

    poses: pd.DataFrame
    steps: pd.DataFrame
    particles: pd.DataFrame
    transients: pd.DataFrame
    parameters: SimulationParameters
    field_shape_px: tuple[int, int]
    body_nm: np.ndarray
    reference_nm: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def tables(self) -> dict[str, pd.DataFrame]:
        """The tables ``simulate`` writes, by file stem (``truth_poses`` ...)."""
        return {
            "truth_poses": self.poses,
            "truth_steps": self.steps,
            "truth_particles": self.particles,
            "truth_transients": self.transients,
        }

    def __getitem__(self, name: str) -> pd.DataFrame:
        """``truth["poses"]`` or ``truth["truth_poses"]``: a table by name."""
        return getattr(self, name.removeprefix("truth_"))


def _actuator_path(
    p: SimulationParameters, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, pd.DataFrame]:
    """Where the actuator dwells: its centroid and orientation at each position.

    Parameters
    ----------
    p : SimulationParameters
    rng : Generator
        The motion generator; draws the step lengths and the transients' gaps.

    Returns
    -------
    centre_nm : (n_positions, 2) array
        Device centroid, nm, relative to position 0 and before placing the scene in the field
        (the scene's coordinates: y up).
    theta_rad : (n_positions,) array
        Orientation relative to position 0, rad, counter-clockwise on screen.
    fraction : (n_positions - 1,) array
        Each step's transient multiplier (1 outside transients).
    transients : DataFrame
        The planted transients, as in :attr:`SimulationTruth.transients`.
    """
    steps_nm, fraction, transients = _step_sizes(p, rng)
    turn_rad = p.curvature_rad_per_mm * steps_nm * 1e-6
    if p.rotation_walk_urad:  # drawn after the steps, so that the steps keep their draws
        turn_rad = turn_rad + rng.normal(0.0, p.rotation_walk_urad * 1e-6, len(turn_rad))
    theta_rad = np.concatenate([[0.0], np.cumsum(turn_rad)])
    # Each step goes along the heading halfway through its turn (an arc's chord).
    heading_mid_rad = p.heading_rad + theta_rad[:-1] + turn_rad / 2
    centre_nm = np.zeros((p.n_positions, 2))
    centre_nm[1:] = np.cumsum(
        steps_nm[:, None] * np.column_stack([np.cos(heading_mid_rad), np.sin(heading_mid_rad)]), axis=0
    )
    return centre_nm, theta_rad, fraction, transients


def _stage_shift(p: SimulationParameters, rng: np.random.Generator, frame: np.ndarray) -> np.ndarray:
    """The stage's translation of the whole scene in each frame.

    Parameters
    ----------
    p : SimulationParameters
    rng : Generator
        The stage generator; draws the jitter, then the drift's random walk (each only if its SD
        is non-zero).
    frame : (T,) int array
        Frame indices 0 .. T-1.

    Returns
    -------
    shift_nm : (T, 2) array
        Translation, nm, in the scene's coordinates (y up): jitter plus linear drift plus the
        drift's random walk.
    """
    shape = (p.n_frames, 2)
    jitter_nm = rng.normal(0.0, p.jitter_nm, shape) if p.jitter_nm else np.zeros(shape)
    walk_nm = (
        np.cumsum(rng.normal(0.0, p.drift_random_walk_nm, shape), axis=0)
        if p.drift_random_walk_nm
        else np.zeros(shape)
    )
    drift_nm = np.asarray(p.drift_nm_per_frame, float) * _FLIP  # given with y down
    return jitter_nm + walk_nm + frame[:, None] * drift_nm[None, :]


def _device_rocking(p: SimulationParameters, rng: np.random.Generator) -> np.ndarray:
    """The device's own turn about its centroid in each frame, (T,) rad, N(0, device_rocking_urad).

    Drawn from the stage generator right after the stage's shift (where the stage's rotation
    jitter was drawn before the device rocked), and only if its SD is non-zero.
    """
    if not p.device_rocking_urad:
        return np.zeros(p.n_frames)
    return rng.normal(0.0, p.device_rocking_urad * 1e-6, p.n_frames)


def _stage_rotation(p: SimulationParameters, rng: np.random.Generator) -> np.ndarray:
    """The stage's rotation of the whole scene about the device centroid per frame, (T,) rad.

    Drawn from the stage generator after the device's rocking, and only if its SD is non-zero.
    """
    if not p.rotation_jitter_urad:
        return np.zeros(p.n_frames)
    return rng.normal(0.0, p.rotation_jitter_urad * 1e-6, p.n_frames)


def _observed_device(
    body_nm: np.ndarray, centre_nm: np.ndarray, theta_rad: np.ndarray,
    camera_shift_nm: np.ndarray, camera_theta_rad: np.ndarray,
) -> np.ndarray:
    """Where the camera sees each device particle in each frame.

    Parameters
    ----------
    body_nm : (n, 2) array
        The constellation relative to its centroid, nm.
    centre_nm, theta_rad : (T, 2), (T,) arrays
        The device's pose per frame, nm and rad.
    camera_shift_nm, camera_theta_rad : (T, 2), (T,) arrays
        The stage motion per frame, nm and rad (rotation about the device centroid).

    Returns
    -------
    (T, n, 2) array
        Particle positions, nm, in the same coordinates as ``centre_nm``.
    """
    return (
        centre_nm[:, None, :]
        + np.einsum("tij,nj->tni", _rotation(theta_rad + camera_theta_rad), body_nm)
        + camera_shift_nm[:, None, :]
    )


def _stage_moved(
    points_nm: np.ndarray, centre_nm: np.ndarray, camera_shift_nm: np.ndarray, camera_theta_rad: np.ndarray
) -> np.ndarray:
    """Where the camera sees points fixed to the substrate: the stage's motion of each frame.

    Parameters
    ----------
    points_nm : (n, 2) array
        The points without stage motion, nm.
    centre_nm : (T, 2) array
        The device's centroid per frame, nm (the stage rotates about it).
    camera_shift_nm, camera_theta_rad : (T, 2), (T,) arrays
        The stage motion per frame, nm and rad.

    Returns
    -------
    (T, n, 2) array, nm
    """
    return (
        centre_nm[:, None, :]
        + np.einsum("tij,tnj->tni", _rotation(camera_theta_rad), points_nm[None, :, :] - centre_nm[:, None, :])
        + camera_shift_nm[:, None, :]
    )


def _device_box(
    p: SimulationParameters, device_obs_nm: np.ndarray, observed_centre_nm: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The device's bounding box along the path, ``(low, high)`` (x, y) nm.

    It holds the constellation's whole disk along the path, as the paper's camera ROI held its
    15 um constellation, and every observed device particle.

    Parameters
    ----------
    p : SimulationParameters
    device_obs_nm : (T, n, 2) array
        Observed device particles, nm.
    observed_centre_nm : (T, 2) array
        Observed device centroid (pose plus stage shift), nm.
    """
    radius = p.constellation_diameter_nm / 2
    low = np.minimum(device_obs_nm.reshape(-1, 2).min(axis=0), observed_centre_nm.min(axis=0) - radius)
    high = np.maximum(device_obs_nm.reshape(-1, 2).max(axis=0), observed_centre_nm.max(axis=0) + radius)
    return low, high


def _reference_reach(
    p: SimulationParameters, low_nm: np.ndarray, high_nm: np.ndarray, cluster_obs_nm: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """How far the references reach beyond the device's box, ``(below, above)``, (2,) nm each.

    ``below`` extends the box towards smaller x and y (the scene's y is up), ``above`` towards
    larger ones, both 0 or more: the band reaches ``reference_band_nm`` below the box's smaller
    y; a cluster, its observed particles ``cluster_obs_nm`` (T, n_reference, 2), wherever they
    are.
    """
    zero = np.zeros(2)
    if not p.n_reference:
        return zero, zero
    if cluster_obs_nm is None:
        return np.array([0.0, p.reference_band_nm]), zero
    points = cluster_obs_nm.reshape(-1, 2)
    return np.maximum(low_nm - points.min(axis=0), 0.0), np.maximum(points.max(axis=0) - high_nm, 0.0)


def _place_scene(
    p: SimulationParameters, low_nm: np.ndarray, high_nm: np.ndarray,
    below_nm: np.ndarray, above_nm: np.ndarray,
) -> tuple[tuple[int, int], np.ndarray]:
    """Size the field (or check the given one) and where the scene's origin goes in it.

    The field holds the device's box along the path and the references beyond it: sized to
    leave the margin at each edge, or, if ``p.field_shape_px`` is given, centred in it.

    Parameters
    ----------
    p : SimulationParameters
    low_nm, high_nm : (2,) arrays
        The device's box (see :func:`_device_box`), nm, before placing.
    below_nm, above_nm : (2,) arrays
        How far the references reach beyond it (see :func:`_reference_reach`), nm.

    Returns
    -------
    field_shape_px : (height, width)
    origin_nm : (2,) array
        Shift, nm, that places the scene in the field.

    Raises
    ------
    InputError
        If ``p.field_shape_px`` is too small for the path.
    """
    margin = p.margin
    low = low_nm - below_nm
    span = high_nm - low_nm + below_nm + above_nm
    if p.field_shape_px is None:
        height_px = int(math.ceil((span[1] + 2 * margin) / p.pixel_size_nm)) + 1
        width_px = int(math.ceil((span[0] + 2 * margin) / p.pixel_size_nm)) + 1
        return (height_px, width_px), margin - low
    height_px, width_px = (int(v) for v in p.field_shape_px)
    field_nm = (np.array([width_px, height_px]) - 1) * p.pixel_size_nm
    need = span + 2 * 4.0 * p.sigma_nm
    if np.any(need > field_nm):
        raise InputError(
            f"the constellation, its path and the references ({span[0] / 1000:.1f} x "
            f"{span[1] / 1000:.1f} um, plus 4 sigma each side) do not fit in the {height_px} x "
            f"{width_px} px field ({field_nm[0] / 1000:.1f} x {field_nm[1] / 1000:.1f} um); enlarge "
            "field_shape_px or reduce constellation_diameter_nm, n_positions or the step size"
        )
    return (height_px, width_px), (field_nm - span) / 2 - low


def _reference_cluster(
    p: SimulationParameters, rng: np.random.Generator, start_nm: np.ndarray
) -> np.ndarray | None:
    """A ``"cluster"`` of references, (n_reference, 2) nm, before placing; None for a band.

    Uniform in a disk of ``reference_cluster_diameter_nm`` whose centre is
    ``reference_distance_nm`` from the device's starting centroid ``start_nm`` (2,), to the right
    of the heading; at least :func:`_cluster_separation` apart.
    """
    if not p.n_reference or p.reference_layout != "cluster":
        return None
    right = np.array([math.sin(p.heading_rad), -math.cos(p.heading_rad)])  # y up
    centre = start_nm + p.reference_distance_nm * right
    points = _place_in_disk(rng, p.n_reference, p.reference_cluster_diameter_nm, _cluster_separation(p),
                            centred=False, what="reference particles",
                            diameter_name="reference_cluster_diameter_nm")
    return centre + points


def _reference_band(
    p: SimulationParameters, rng: np.random.Generator, low_nm: np.ndarray, high_nm: np.ndarray
) -> np.ndarray:
    """A ``"band"`` of references below the device's placed box on screen, (n_reference, 2) nm.

    Uniform in ``reference_band_nm`` below the box's smaller y (the scene's y is up; a gap of
    half the minimum separation), over the box's x, at least ``min_separation_nm`` apart.
    """
    y0 = low_nm[1] - p.reference_band_nm
    y1 = low_nm[1] - p.min_separation_nm / 2
    return _place_in_band(rng, p.n_reference, (low_nm[0], high_nm[0]), (y0, y1), p.min_separation_nm)


def _particle_spread(p: SimulationParameters, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Each particle's photon factor and PSF sigma: how unequal the particles are.

    Parameters
    ----------
    p : SimulationParameters
    rng : Generator
        The particle generator (its own, so that the other draws do not depend on it).

    Returns
    -------
    photon_factor : (n_particles + n_reference,) array
        ``photon_ratio ** linspace(-1/2, 1/2, n)`` in a random order: the brightest over the
        dimmest is exactly ``photon_ratio`` and their geometric mean is 1 (1 for a lone particle).
    sigma_nm : (n_particles + n_reference,) array
        ``sigma_nm`` times factors uniform in [1 - sigma_spread, 1 + sigma_spread].
    """
    n_all = p.n_particles + p.n_reference
    exponent = np.linspace(-0.5, 0.5, n_all) if n_all > 1 else np.zeros(n_all)
    photon_factor = rng.permutation(p.photon_ratio ** exponent)
    sigma_nm = p.sigma_nm * rng.uniform(1.0 - p.sigma_spread, 1.0 + p.sigma_spread, n_all)
    return photon_factor, sigma_nm


def _placed_references(
    p: SimulationParameters, rng: np.random.Generator, cluster_nm: np.ndarray | None,
    origin_nm: np.ndarray, low_nm: np.ndarray, high_nm: np.ndarray,
) -> np.ndarray:
    """The references placed in the field without stage motion, (n_reference, 2) nm.

    Parameters
    ----------
    p : SimulationParameters
    rng : Generator
        The geometry generator, after it placed the constellation; draws a band.
    cluster_nm : (n_reference, 2) array or None
        A cluster before placing (see :func:`_reference_cluster`), or None for a band.
    origin_nm : (2,) array
        The shift that places the scene in the field.
    low_nm, high_nm : (2,) arrays
        The device's placed box, nm, beside which a band lies.
    """
    if cluster_nm is not None:
        return cluster_nm + origin_nm
    if p.n_reference:
        return _reference_band(p, rng, low_nm, high_nm)
    return np.zeros((0, 2))


def _photons(
    p: SimulationParameters, frame: np.ndarray, photon_factor: np.ndarray, x_px: np.ndarray, width_px: int
) -> np.ndarray:
    """Photons per particle per frame, (T, n_particles + n_reference), as drawn.

    ``photons`` times each particle's factor, times the illumination ``1 + g (2 x / W - 1)`` at
    its position ``x_px`` (T, n_all) in the field of ``width_px`` W, times the bleaching decay.
    ``frame`` is the (T,) array of frame indices.
    """
    illumination = 1.0 + p.illumination_gradient * (2.0 * x_px / width_px - 1.0)
    photons = float(p.photons) * photon_factor[None, :] * illumination
    if p.bleach_particles:
        start = p.n_frames // 2 if p.bleach_start_frame is None else p.bleach_start_frame
        decay = np.exp(-np.clip(frame - start, 0, None) / p.bleach_time_constant_frames)
        photons[:, list(p.bleach_particles)] *= decay[:, None]
    return photons


def background_photons(params: SimulationParameters, height_px: int) -> np.ndarray:
    """Expected background photons per pixel in each row of the field, (height_px,).

    ``background_photons`` times ``1 + g (2 y / H - 1)``, y the row (pixel centre) and H the
    field's height in pixels, g the ``background_gradient``.
    """
    y_px = np.arange(height_px, dtype=np.float64)
    return float(params.background_photons) * (1.0 + params.background_gradient * (2.0 * y_px / height_px - 1.0))


def _poses_table(
    frame: np.ndarray, position: np.ndarray, centre_nm: np.ndarray, theta_rad: np.ndarray,
    camera_shift_nm: np.ndarray, camera_theta_rad: np.ndarray,
) -> pd.DataFrame:
    """The truth's ``poses`` table (see :class:`SimulationTruth`).

    Parameters
    ----------
    frame, position : (T,) int arrays
        Frame index and the actuator position it shows.
    centre_nm, theta_rad : (T, 2), (T,) arrays
        The device's placed pose per frame in the image's coordinates (y down), nm and rad.
    camera_shift_nm, camera_theta_rad : (T, 2), (T,) arrays
        The stage motion per frame in the image's coordinates, nm and rad.
    """
    return pd.DataFrame(
        {
            "frame": frame,
            "position": position,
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


def _steps_table(
    p: SimulationParameters, frame: np.ndarray, position: np.ndarray, centre_nm: np.ndarray,
    theta_rad: np.ndarray, fraction: np.ndarray,
) -> pd.DataFrame:
    """The truth's ``steps`` table: differences of successive frames' poses.

    Parameters
    ----------
    p : SimulationParameters
    frame, position : (T,) int arrays
        Frame index and the actuator position it shows.
    centre_nm, theta_rad : (T, 2), (T,) arrays
        The device's placed pose per frame in the image's coordinates (y down), nm and rad.
    fraction : (n_positions - 1,) array
        Each actuator step's transient multiplier.

    Returns
    -------
    DataFrame, T - 1 rows
        ``along_nm`` is along the straight line from the first to the last pose (along the
        heading if they coincide); ``transient_fraction`` is NaN for rests.
    """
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


def _particles_table(
    p: SimulationParameters, frame: np.ndarray, all_obs_nm: np.ndarray, photons: np.ndarray,
    sigma_nm: np.ndarray,
) -> pd.DataFrame:
    """The truth's ``particles`` table: one row per particle per frame, frame-major.

    Parameters
    ----------
    p : SimulationParameters
    frame : (T,) int array
    all_obs_nm : (T, n_particles + n_reference, 2) array
        Observed positions in the image's coordinates (y down), nm; device particles first, then
        references.
    photons : (T, n_particles + n_reference) array
        Photons per particle per frame.
    sigma_nm : (n_particles + n_reference,) array
        Each particle's PSF sigma, nm.
    """
    n_all = p.n_particles + p.n_reference
    roles = np.array(["device"] * p.n_particles + ["reference"] * p.n_reference, dtype=object)
    return pd.DataFrame(
        {
            "frame": np.repeat(frame, n_all),
            "particle": np.tile(np.arange(n_all), p.n_frames),
            "role": np.tile(roles, p.n_frames),
            "x_nm": all_obs_nm[:, :, 0].ravel(),
            "y_nm": all_obs_nm[:, :, 1].ravel(),
            "x_px": all_obs_nm[:, :, 0].ravel() / p.pixel_size_nm,
            "y_px": all_obs_nm[:, :, 1].ravel() / p.pixel_size_nm,
            "photons": photons.ravel(),
            "sigma_nm": np.tile(sigma_nm, p.n_frames),
        }
    )


# ---------------------------------------------------------------------------------------------
# Memory and disk, estimated before they are allocated
# ---------------------------------------------------------------------------------------------

#: Bytes the truth takes per particle and frame at its peak (its arrays and tables: about 200
#: measured) and when written (about 130 of CSV text), with room to spare.
TRUTH_BYTES_PER_PARTICLE_FRAME = 512
#: Bytes one frame takes per pixel while it is rendered (float64 expected counts, their copy,
#: the Poisson draw and the signal), times 3 for RGB.
RENDER_BYTES_PER_PIXEL = 32


def _gb(n_bytes: float) -> str:
    return f"{n_bytes / 1e9:.3g} GB" if n_bytes >= 1e8 else f"{n_bytes / 1e6:.3g} MB"


def available_memory_bytes() -> int | None:
    """The memory the machine can give now (Linux's MemAvailable, else free pages), or None."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _refuse_above(needed: float, limit: int | None, what: str, where: str, fix: str) -> None:
    if limit is not None and needed > limit:
        raise InputError(f"{what} needs about {_gb(needed)} of {where}, more than the {_gb(limit)} available; {fix}")


def truth_bytes(p: SimulationParameters) -> int:
    """An upper estimate of the memory the truth of ``p`` takes, bytes."""
    return p.n_frames * (p.n_particles + p.n_reference + 1) * TRUTH_BYTES_PER_PARTICLE_FRAME


def stack_bytes(truth: SimulationTruth) -> int:
    """The rendered stack's size, bytes."""
    return math.prod(stack_shape(truth)) * stack_dtype(truth.parameters).itemsize


def check_truth_fits(p: SimulationParameters) -> None:
    """Refuse, before anything is drawn, a truth larger than the memory available."""
    _refuse_above(truth_bytes(p), available_memory_bytes(),
                  f"the truth of {p.n_positions} positions x {p.frames_per_position} frames of "
                  f"{p.n_particles + p.n_reference} particles", "memory", "simulate fewer positions or particles")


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
        _refuse_above(stack_bytes(truth) + frame, available_memory_bytes(), what, "memory",
                      fix + ", or write it to disk frame by frame (write_simulation, the CLI's simulate)")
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


def simulate_truth(params: SimulationParameters) -> SimulationTruth:
    """The scene, motion and camera-frame motion of an experiment, without rendering pixels.

    The scene is built in coordinates with y up, where the angles are counter-clockwise on
    screen, placed in the field and then turned into the image's coordinates (y down).
    """
    p = params
    check_truth_fits(p)
    # Child 3 draws the noise in render_frames; child 4 came later, so that the others keep
    # their draws (spawn(n) gives the same first children whatever n).
    geometry_rng, motion_rng, stage_rng, _, particle_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(p.seed).spawn(5)
    )
    body = _place_in_disk(geometry_rng, p.n_particles, p.constellation_diameter_nm, p.min_separation_nm)
    centre_pos, theta_pos, fraction, transients = _actuator_path(p, motion_rng)

    frame = np.arange(p.n_frames)
    position = frame // p.frames_per_position
    camera_shift = _stage_shift(p, stage_rng, frame)
    theta = theta_pos[position] + _device_rocking(p, stage_rng)
    camera_theta = _stage_rotation(p, stage_rng)

    device_obs = _observed_device(body, centre_pos[position], theta, camera_shift, camera_theta)
    cluster = _reference_cluster(p, geometry_rng, centre_pos[0])
    cluster_obs = None if cluster is None else _stage_moved(cluster, centre_pos[position], camera_shift, camera_theta)
    low, high = _device_box(p, device_obs, centre_pos[position] + camera_shift)
    field_shape_px, origin = _place_scene(p, low, high, *_reference_reach(p, low, high, cluster_obs))
    device_obs, centre = device_obs + origin, centre_pos[position] + origin
    reference = _placed_references(p, geometry_rng, cluster, origin, low + origin, high + origin)
    reference_obs = _stage_moved(reference, centre, camera_shift, camera_theta)

    # From the scene's coordinates (y up) to the image's (y down); the angles stay as they are.
    height_px = field_shape_px[0]
    device_obs, centre, reference, reference_obs = (
        _to_image(points, height_px, p.pixel_size_nm) for points in (device_obs, centre, reference, reference_obs)
    )
    camera_shift, body = camera_shift * _FLIP, body * _FLIP
    all_obs = np.concatenate([device_obs, reference_obs], axis=1)
    photon_factor, sigma_nm = _particle_spread(p, particle_rng)
    photons = _photons(p, frame, photon_factor, all_obs[:, :, 0] / p.pixel_size_nm, field_shape_px[1])
    return SimulationTruth(
        poses=_poses_table(frame, position, centre, theta, camera_shift, camera_theta),
        steps=_steps_table(p, frame, position, centre, theta, fraction),
        particles=_particles_table(p, frame, all_obs, photons, sigma_nm),
        transients=transients,
        parameters=p,
        field_shape_px=field_shape_px,
        body_nm=body,
        reference_nm=reference + 0.0,
    )


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------


def _pixel_fractions(centre_px: float, sigma_px: float, first: int, count: int) -> np.ndarray:
    """Fractions of a unit 1-D Gaussian falling in pixels ``first .. first+count-1``."""
    edges = np.arange(first, first + count + 1, dtype=np.float64) - 0.5
    cdf = 0.5 * erf((edges - centre_px) / (math.sqrt(2.0) * sigma_px))
    return np.diff(cdf)


def _expected_photons(truth: SimulationTruth, frame: int, image: np.ndarray) -> None:
    """Add each particle's expected photon counts to ``image`` (Y, X), in place."""
    p = truth.parameters
    height, width = image.shape
    n_all = p.n_particles + p.n_reference
    rows = truth.particles.iloc[frame * n_all : (frame + 1) * n_all]
    columns = (rows[name].to_numpy() for name in ("x_px", "y_px", "photons", "sigma_nm"))
    for x_px, y_px, n_photons, sigma_nm in zip(*columns):
        sigma_px = sigma_nm / p.pixel_size_nm
        half = int(math.ceil(7.0 * sigma_px)) + 1
        x0 = max(int(round(x_px)) - half, 0)
        x1 = min(int(round(x_px)) + half + 1, width)
        y0 = max(int(round(y_px)) - half, 0)
        y1 = min(int(round(y_px)) + half + 1, height)
        if x1 <= x0 or y1 <= y0:
            continue
        fx = _pixel_fractions(x_px, sigma_px, x0, x1 - x0)
        fy = _pixel_fractions(y_px, sigma_px, y0, y1 - y0)
        image[y0:y1, x0:x1] += n_photons * np.outer(fy, fx)


def _camera_readout(
    expected: np.ndarray, p: SimulationParameters, rng: np.random.Generator, dtype: np.dtype
) -> np.ndarray:
    """What the camera reads of expected photons (..., Y, X): shot noise, then :func:`_to_adu`.

    The noise is drawn from the field's bottom row up, the raster of the scene's y-up
    coordinates, as the simulator drew it when its image was the scene unflipped: a stack is
    bit for bit the upside-down image of the one drawn then for the mirrored scene.
    """
    bottom_up = expected[..., ::-1, :]
    return np.ascontiguousarray(_to_adu(rng.poisson(bottom_up), p, rng, dtype)[..., ::-1, :])


def _to_adu(photo_electrons: np.ndarray, p: SimulationParameters, rng: np.random.Generator, dtype: np.dtype) -> np.ndarray:
    signal = photo_electrons.astype(np.float64)
    if p.read_noise_e:
        signal += rng.normal(0.0, p.read_noise_e, signal.shape)
    adu = np.rint(p.gain_adu_per_photon * signal + p.offset_adu)
    return np.clip(adu, 0, 2**p.bit_depth - 1).astype(dtype)


def stack_dtype(params: SimulationParameters) -> np.dtype:
    """uint8 for up to 8 bits, else uint16."""
    return np.dtype(np.uint8 if params.bit_depth <= 8 else np.uint16)


def stack_shape(truth: SimulationTruth) -> tuple[int, ...]:
    """(T, Y, X) or (T, Y, X, 3) of the rendered stack."""
    p = truth.parameters
    shape = (p.n_frames, *truth.field_shape_px)
    return (*shape, 3) if p.rgb else shape


def render_frames(truth: SimulationTruth) -> Iterator[np.ndarray]:
    """Render the frames one at a time, in order.

    Yields
    ------
    frame : ndarray, (Y, X) or (Y, X, 3), uint8 or uint16
        ADU after shot noise, read noise, gain, offset and clipping. The same truth always
        yields the same frames.
    """
    p = truth.parameters
    noise_rng = np.random.default_rng(np.random.SeedSequence(p.seed).spawn(4)[3])
    dtype = stack_dtype(p)
    height, width = truth.field_shape_px
    background = np.repeat(background_photons(p, height)[:, None], width, axis=1)
    for frame in range(p.n_frames):
        expected = background.copy()
        _expected_photons(truth, frame, expected)
        green = _camera_readout(expected, p, noise_rng, dtype)
        if not p.rgb:
            yield green
            continue
        red, blue = _camera_readout(np.stack([background, background]), p, noise_rng, dtype)
        yield np.stack([red, green, blue], axis=-1)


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


SIMULATION_FILES = ("stack.ome.tif", "truth_poses.csv", "truth_steps.csv", "truth_particles.csv",
                    "truth_transients.csv", "truth_parameters.json")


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
            write_ome_tiff(tmp / "stack.ome.tif", render_frames(truth), stack_shape(truth), stack_dtype(p),
                           p.pixel_size_nm)
            for stem, table in truth.tables().items():
                atomic_write_text(tmp / f"{stem}.csv", table.to_csv(index=False))
            meta = {"parameters": p.to_dict(), "field_shape_px": list(truth.field_shape_px),
                    "n_frames": p.n_frames, "pixel_size_nm": p.pixel_size_nm}
            atomic_write_text(tmp / "truth_parameters.json", json.dumps(meta, indent=2))
    return out
