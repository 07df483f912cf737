"""Ground-truth simulator: what the paper's microscope records of a stepping scratch drive.

The scene
    A rigid constellation of ``n_particles`` fluorescent nanoparticles, placed at random in a
    disk of ``constellation_diameter_nm`` (at least ``min_separation_nm`` apart), rides on the
    actuator; ``n_reference`` stationary particles sit on the substrate in a band beside the path.
The motion
    The actuator dwells at ``n_positions`` positions and the camera takes
    ``frames_per_position`` frames at each. Between positions it steps forward along its heading
    by a step drawn from N(``step_mean_nm``, ``step_sd_nm``) (negative draws clipped to 0), and
    turns by ``curvature_rad_per_mm`` times the step length. Optional transients: at
    ``n_transients`` aperiodic places the step drops to ``transient_depth`` of nominal and
    recovers linearly over ``transient_length_steps`` steps.
The camera frame
    Each frame the whole scene is moved rigidly by the stage: a rotation by
    N(0, ``rotation_jitter_urad``) about the device centroid, then a translation by the
    per-frame jitter N(0, ``jitter_nm``) per axis plus drift (``drift_nm_per_frame`` times the
    frame index plus a random walk of ``drift_random_walk_nm`` per frame). References see the
    same motion, which is what lets them correct it.
The optics and camera
    A Gaussian PSF of ``sigma_nm`` integrated over square pixels of pitch ``pixel_size_nm``
    (erf photon fractions), ``photons`` photons per particle per frame, ``background_photons``
    (the paper's b²) per pixel, Poisson shot noise, Gaussian read noise, ``gain_adu_per_photon``,
    ``offset_adu``, rounding and clipping at ``bit_depth`` bits. RGB output puts the signal in
    green and background noise alone in red and blue. Bleaching particles lose their photons as
    exp(-(frame - start) / tau) from ``bleach_start_frame`` on.

Coordinates follow the contract: pixel centres at integer coordinates, ``x_nm = x_px *
pixel_size_nm``, angles counter-clockwise in (x, y) with y downwards (``atan2(dy, dx)``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.special import erf

from .errors import InputError
from .io import atomic_write_text, write_ome_tiff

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
    reference_band_nm: float = 4000.0
    # motion
    n_positions: int = 500
    frames_per_position: int = 2
    step_mean_nm: float = 47.3
    step_sd_nm: float = 10.6
    heading_rad: float = 0.0
    curvature_rad_per_mm: float = -1.91
    n_transients: int = 0
    transient_depth: float = 0.35
    transient_length_steps: int = 6
    # camera-frame motion
    jitter_nm: float = 0.0
    rotation_jitter_urad: float = 0.0
    drift_nm_per_frame: tuple[float, float] = (0.0, 0.0)
    drift_random_walk_nm: float = 0.0
    # optics
    sigma_nm: float = 160.0
    pixel_size_nm: float = 46.82
    photons: float = 257000.0
    background_photons: float = 15.0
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


#: Named starting points; ``simulate(preset, **overrides)`` changes any field.
PRESETS: dict[str, dict[str, Any]] = {
    # The paper's optics and constellation; 500 positions x 2 frames; translation jitter so
    # the pooled centroid uncertainty is ~0.9 nm per axis (sqrt(0.89^2 + 0.13^2)) and rotation
    # jitter so the orientation SD is near the paper's 70.7 urad.
    "paper": dict(
        n_particles=10,
        constellation_diameter_nm=15000.0,
        n_positions=500,
        jitter_nm=0.89,
        rotation_jitter_urad=66.0,
        n_transients=3,
    ),
    # Same optics, fewer particles and positions: tests and napari's sample data.
    "small": dict(
        n_particles=6,
        constellation_diameter_nm=8000.0,
        n_positions=40,
        jitter_nm=0.89,
        rotation_jitter_urad=66.0,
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
        raise InputError(
            f"unknown simulation parameter {unknown[0]!r}; known ones are {', '.join(sorted(known))}"
        )
    values = {**PRESETS[preset], **overrides}
    for name in ("drift_nm_per_frame", "bleach_particles", "field_shape_px"):
        if values.get(name) is not None and not isinstance(values[name], tuple):
            values[name] = tuple(values[name])
    params = SimulationParameters(**values)
    _check(params)
    return params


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
    need(0 <= p.transient_depth <= 1, "transient_depth is a fraction of the nominal step, 0 to 1")
    need(p.n_transients >= 0, "n_transients must be 0 or more")
    need(p.transient_length_steps >= 1, "transient_length_steps must be at least 1")
    need(
        p.n_transients * (p.transient_length_steps + 2) <= max(p.n_positions - 1, 0),
        f"{p.n_transients} transients of {p.transient_length_steps} steps do not fit in "
        f"{p.n_positions - 1} steps; use fewer or shorter transients or more positions",
    )
    need(p.jitter_nm >= 0 and p.rotation_jitter_urad >= 0 and p.drift_random_walk_nm >= 0,
         "jitter, rotation jitter and drift random walk are standard deviations: 0 or more")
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


# ---------------------------------------------------------------------------------------------
# Geometry and motion
# ---------------------------------------------------------------------------------------------


def _place_in_disk(
    rng: np.random.Generator, n: int, diameter_nm: float, min_separation_nm: float
) -> np.ndarray:
    """``n`` points uniform in a disk, pairwise at least ``min_separation_nm`` apart.

    Returns (n, 2) nm relative to the points' centroid.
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
                    return out - out.mean(axis=0)
    raise InputError(
        f"cannot place {n} particles at least {min_separation_nm:g} nm apart in a "
        f"{diameter_nm:g} nm disk; lower min_separation_nm or enlarge constellation_diameter_nm"
    )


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
    """Rotation matrices of shape (..., 2, 2) for angles in rad (counter-clockwise in x, y)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


@dataclass
class SimulationTruth:
    """The ground truth of a simulated stack.

    Attributes
    ----------
    poses : DataFrame, one row per frame
        ``frame, position`` (actuator position index), ``x_nm, y_nm`` (device centroid in image
        coordinates without stage motion), ``theta_urad`` (orientation relative to frame 0),
        ``camera_dx_nm, camera_dy_nm, camera_dtheta_urad`` (the stage motion of that frame:
        jitter plus drift; the rotation is about the device centroid), and
        ``observed_x_nm, observed_y_nm, observed_theta_urad`` (pose plus stage motion: what the
        image shows).
    steps : DataFrame, one row per pair of successive frames
        The columns of the contract's ``steps.csv`` (true values: differences of the poses) and
        ``transient_fraction`` (the step's multiplier, 1 outside transients, NaN for rests).
    particles : DataFrame, one row per particle per frame
        ``frame, particle, role, x_nm, y_nm, x_px, y_px, photons``: where each PSF is drawn.
    transients : DataFrame
        ``start_interval_step`` (index of the first affected step), ``length_steps``,
        ``depth_fraction``.
    parameters : SimulationParameters
    field_shape_px : (height, width)
    body_nm : (n_particles, 2) array
        The constellation in its own frame, relative to its centroid, at frame 0's orientation.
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


def simulate_truth(params: SimulationParameters) -> SimulationTruth:
    """The scene, motion and camera-frame motion of an experiment, without rendering pixels."""
    p = params
    geometry_rng, motion_rng, stage_rng, _ = (
        np.random.default_rng(s) for s in np.random.SeedSequence(p.seed).spawn(4)
    )
    body = _place_in_disk(geometry_rng, p.n_particles, p.constellation_diameter_nm, p.min_separation_nm)

    # Actuator path, one entry per position.
    steps_nm, fraction, transients = _step_sizes(p, motion_rng)
    turn = p.curvature_rad_per_mm * steps_nm * 1e-6
    theta_pos = np.concatenate([[0.0], np.cumsum(turn)])
    heading_mid = p.heading_rad + theta_pos[:-1] + turn / 2
    centre_pos = np.zeros((p.n_positions, 2))
    centre_pos[1:] = np.cumsum(steps_nm[:, None] * np.column_stack([np.cos(heading_mid), np.sin(heading_mid)]), axis=0)

    frame = np.arange(p.n_frames)
    position = frame // p.frames_per_position
    centre = centre_pos[position]
    theta = theta_pos[position]

    # Stage motion per frame.
    jitter = stage_rng.normal(0.0, p.jitter_nm, (p.n_frames, 2)) if p.jitter_nm else np.zeros((p.n_frames, 2))
    walk = (
        np.cumsum(stage_rng.normal(0.0, p.drift_random_walk_nm, (p.n_frames, 2)), axis=0)
        if p.drift_random_walk_nm
        else np.zeros((p.n_frames, 2))
    )
    camera_shift = jitter + walk + frame[:, None] * np.asarray(p.drift_nm_per_frame, float)[None, :]
    camera_theta = (
        stage_rng.normal(0.0, p.rotation_jitter_urad * 1e-6, p.n_frames)
        if p.rotation_jitter_urad
        else np.zeros(p.n_frames)
    )

    # Observed device particles before placing the scene in the field: (T, n, 2).
    device_obs = (
        centre[:, None, :]
        + np.einsum("tij,nj->tni", _rotation(theta + camera_theta), body)
        + camera_shift[:, None, :]
    )

    # Place the scene so that everything is at least the margin inside the field.
    # The field holds the constellation's whole disk along the path, as the paper's camera ROI
    # held its 15 um constellation.
    margin = p.margin
    radius = p.constellation_diameter_nm / 2
    observed_centre = centre + camera_shift
    low = np.minimum(device_obs.reshape(-1, 2).min(axis=0), observed_centre.min(axis=0) - radius)
    high = np.maximum(device_obs.reshape(-1, 2).max(axis=0), observed_centre.max(axis=0) + radius)
    reference_band = p.reference_band_nm if p.n_reference else 0.0
    span = high - low + np.array([0.0, reference_band])
    if p.field_shape_px is None:
        height_px = int(math.ceil((span[1] + 2 * margin) / p.pixel_size_nm)) + 1
        width_px = int(math.ceil((span[0] + 2 * margin) / p.pixel_size_nm)) + 1
        origin = margin - low
    else:
        height_px, width_px = (int(v) for v in p.field_shape_px)
        field_nm = (np.array([width_px, height_px]) - 1) * p.pixel_size_nm
        need = span + 2 * 4.0 * p.sigma_nm
        if np.any(need > field_nm):
            raise InputError(
                f"the constellation and its path ({span[0] / 1000:.1f} x {span[1] / 1000:.1f} um, "
                f"plus 4 sigma each side) do not fit in the {height_px} x {width_px} px field "
                f"({field_nm[0] / 1000:.1f} x {field_nm[1] / 1000:.1f} um); enlarge field_shape_px "
                "or reduce constellation_diameter_nm, n_positions or the step size"
            )
        origin = (field_nm - span) / 2 - low
    device_obs = device_obs + origin
    centre = centre + origin

    # Stationary references in a band below the device's path, under the same stage motion.
    if p.n_reference:
        y0 = high[1] + origin[1] + p.min_separation_nm / 2
        y1 = high[1] + origin[1] + reference_band
        x0, x1 = low[0] + origin[0], high[0] + origin[0]
        reference = _place_in_band(geometry_rng, p.n_reference, (x0, x1), (y0, y1), p.min_separation_nm)
        reference_obs = (
            centre[:, None, :]
            + np.einsum("tij,tnj->tni", _rotation(camera_theta), reference[None, :, :] - centre[:, None, :])
            + camera_shift[:, None, :]
        )
    else:
        reference = np.zeros((0, 2))
        reference_obs = np.zeros((p.n_frames, 0, 2))

    # Photons per particle per frame, with bleaching.
    n_all = p.n_particles + p.n_reference
    photons = np.full((p.n_frames, n_all), float(p.photons))
    if p.bleach_particles:
        start = p.n_frames // 2 if p.bleach_start_frame is None else p.bleach_start_frame
        decay = np.exp(-np.clip(frame - start, 0, None) / p.bleach_time_constant_frames)
        photons[:, list(p.bleach_particles)] *= decay[:, None]

    poses = pd.DataFrame(
        {
            "frame": frame,
            "position": position,
            "x_nm": centre[:, 0],
            "y_nm": centre[:, 1],
            "theta_urad": theta * 1e6,
            "camera_dx_nm": camera_shift[:, 0],
            "camera_dy_nm": camera_shift[:, 1],
            "camera_dtheta_urad": camera_theta * 1e6,
            "observed_x_nm": centre[:, 0] + camera_shift[:, 0],
            "observed_y_nm": centre[:, 1] + camera_shift[:, 1],
            "observed_theta_urad": (theta + camera_theta) * 1e6,
        }
    )

    dx = np.diff(centre[:, 0])
    dy = np.diff(centre[:, 1])
    total = centre[-1] - centre[0]
    norm = np.hypot(*total)
    direction = total / norm if norm > 0 else np.array([math.cos(p.heading_rad), math.sin(p.heading_rad)])
    is_step = np.diff(position) > 0
    step_fraction = np.full(p.n_frames - 1, np.nan)
    step_fraction[is_step] = fraction[position[1:][is_step] - 1]
    steps = pd.DataFrame(
        {
            "interval": np.arange(p.n_frames - 1),
            "frame_a": frame[:-1],
            "frame_b": frame[1:],
            "kind": np.where(is_step, "step", "rest"),
            "dx_nm": dx,
            "dy_nm": dy,
            "distance_nm": np.hypot(dx, dy),
            "along_nm": dx * direction[0] + dy * direction[1],
            "dtheta_urad": np.diff(theta) * 1e6,
            "transient_fraction": step_fraction,
        }
    )

    all_obs = np.concatenate([device_obs, reference_obs], axis=1)  # (T, n_all, 2)
    particles = pd.DataFrame(
        {
            "frame": np.repeat(frame, n_all),
            "particle": np.tile(np.arange(n_all), p.n_frames),
            "role": np.tile(np.array(["device"] * p.n_particles + ["reference"] * p.n_reference, dtype=object), p.n_frames),
            "x_nm": all_obs[:, :, 0].ravel(),
            "y_nm": all_obs[:, :, 1].ravel(),
            "x_px": all_obs[:, :, 0].ravel() / p.pixel_size_nm,
            "y_px": all_obs[:, :, 1].ravel() / p.pixel_size_nm,
            "photons": photons.ravel(),
        }
    )
    return SimulationTruth(
        poses=poses,
        steps=steps,
        particles=particles,
        transients=transients,
        parameters=p,
        field_shape_px=(height_px, width_px),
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
    sigma_px = p.sigma_nm / p.pixel_size_nm
    half = int(math.ceil(7.0 * sigma_px)) + 1
    height, width = image.shape
    n_all = p.n_particles + p.n_reference
    rows = truth.particles.iloc[frame * n_all : (frame + 1) * n_all]
    for x_px, y_px, n_photons in zip(rows["x_px"].to_numpy(), rows["y_px"].to_numpy(), rows["photons"].to_numpy()):
        x0 = max(int(round(x_px)) - half, 0)
        x1 = min(int(round(x_px)) + half + 1, width)
        y0 = max(int(round(y_px)) - half, 0)
        y1 = min(int(round(y_px)) + half + 1, height)
        if x1 <= x0 or y1 <= y0:
            continue
        fx = _pixel_fractions(x_px, sigma_px, x0, x1 - x0)
        fy = _pixel_fractions(y_px, sigma_px, y0, y1 - y0)
        image[y0:y1, x0:x1] += n_photons * np.outer(fy, fx)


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
    for frame in range(p.n_frames):
        expected = np.full((height, width), float(p.background_photons))
        _expected_photons(truth, frame, expected)
        green = _to_adu(noise_rng.poisson(expected), p, noise_rng, dtype)
        if not p.rgb:
            yield green
            continue
        background = np.full((2, height, width), float(p.background_photons))
        red, blue = _to_adu(noise_rng.poisson(background), p, noise_rng, dtype)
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
        If ``out_dir`` already holds any of these files and ``force`` is false.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} is a file; give a folder for --out")
    existing = [name for name in SIMULATION_FILES if (out / name).exists()]
    if existing and not force:
        raise InputError(
            f"{out} already holds {existing[0]}; choose another --out folder or pass --force to replace it"
        )
    out.mkdir(parents=True, exist_ok=True)
    p = truth.parameters
    write_ome_tiff(out / "stack.ome.tif", render_frames(truth), stack_shape(truth), stack_dtype(p), p.pixel_size_nm)
    for stem, table in truth.tables().items():
        atomic_write_text(out / f"{stem}.csv", table.to_csv(index=False))
    meta = {"parameters": p.to_dict(), "field_shape_px": list(truth.field_shape_px),
            "n_frames": p.n_frames, "pixel_size_nm": p.pixel_size_nm}
    atomic_write_text(out / "truth_parameters.json", json.dumps(meta, indent=2))
    return out
