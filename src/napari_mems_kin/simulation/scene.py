"""The scene's geometry and motion, drawn: the constellation, its path and rocking, the stage's
motion, the references, each particle's photons and width, and the field that holds them (see
:mod:`napari_mems_kin.simulation.simulator` for the physics; the scene is built with y up and
turned into the image's coordinates, y down, once placed in the field).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InputError
from ..kinematics.registration import rotation_matrix
from .parameters import SimulationParameters

__all__ = ["Scene", "SimulationTruth", "background_photons", "draw_scene"]


def _place_in_disk(
    rng: np.random.Generator,
    n: int,
    diameter_nm: float,
    min_separation_nm: float,
    centred: bool = True,
    what: str = "particles",
    diameter_name: str = "constellation_diameter_nm",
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
    rng: np.random.Generator,
    n: int,
    x_range: tuple[float, float],
    y_range: tuple[float, float],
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
            deviation[index] = (
                shocks[index] if index == 0 else phi * deviation[index - 1] + math.sqrt(1 - phi**2) * shocks[index]
            )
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
        np.cumsum(rng.normal(0.0, p.drift_random_walk_nm, shape), axis=0) if p.drift_random_walk_nm else np.zeros(shape)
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
    body_nm: np.ndarray,
    centre_nm: np.ndarray,
    theta_rad: np.ndarray,
    camera_shift_nm: np.ndarray,
    camera_theta_rad: np.ndarray,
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
        + np.einsum("tij,nj->tni", rotation_matrix(theta_rad + camera_theta_rad), body_nm)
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
        + np.einsum("tij,tnj->tni", rotation_matrix(camera_theta_rad), points_nm[None, :, :] - centre_nm[:, None, :])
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
    p: SimulationParameters,
    low_nm: np.ndarray,
    high_nm: np.ndarray,
    below_nm: np.ndarray,
    above_nm: np.ndarray,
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


def _reference_cluster(p: SimulationParameters, rng: np.random.Generator, start_nm: np.ndarray) -> np.ndarray | None:
    """A ``"cluster"`` of references, (n_reference, 2) nm, before placing; None for a band.

    Uniform in a disk of ``reference_cluster_diameter_nm`` whose centre is
    ``reference_distance_nm`` from the device's starting centroid ``start_nm`` (2,), to the right
    of the heading; at least :func:`_cluster_separation` apart.
    """
    if not p.n_reference or p.reference_layout != "cluster":
        return None
    right = np.array([math.sin(p.heading_rad), -math.cos(p.heading_rad)])  # y up
    centre = start_nm + p.reference_distance_nm * right
    points = _place_in_disk(
        rng,
        p.n_reference,
        p.reference_cluster_diameter_nm,
        _cluster_separation(p),
        centred=False,
        what="reference particles",
        diameter_name="reference_cluster_diameter_nm",
    )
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
    photon_factor = rng.permutation(p.photon_ratio**exponent)
    sigma_nm = p.sigma_nm * rng.uniform(1.0 - p.sigma_spread, 1.0 + p.sigma_spread, n_all)
    return photon_factor, sigma_nm


def _placed_references(
    p: SimulationParameters,
    rng: np.random.Generator,
    cluster_nm: np.ndarray | None,
    origin_nm: np.ndarray,
    low_nm: np.ndarray,
    high_nm: np.ndarray,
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


@dataclass(frozen=True, eq=False)
class Scene:
    """What :func:`draw_scene` draws: a frame's poses and particles, in the image's coordinates
    (y down), nm and rad; T frames, n particles (device first, then references).

    Attributes
    ----------
    frame, position : (T,) int arrays
        Frame index and the actuator position it shows.
    centre_nm, theta_rad : (T, 2), (T,) arrays
        The device's placed pose per frame (its rocking included).
    camera_shift_nm, camera_theta_rad : (T, 2), (T,) arrays
        The stage motion per frame (the rotation is about the device centroid).
    fraction : (n_positions - 1,) array
        Each actuator step's transient multiplier.
    transients : DataFrame
        The planted transients, as in :attr:`SimulationTruth.transients`.
    observed_nm : (T, n, 2) array
        Where the camera sees each particle.
    photons : (T, n) array
        Photons per particle per frame.
    sigma_nm : (n,) array
        Each particle's PSF sigma.
    field_shape_px : (height, width)
    body_nm : (n_particles, 2) array
        The constellation relative to its centroid at orientation 0.
    reference_nm : (n_reference, 2) array
        The references without stage motion.
    """

    frame: np.ndarray
    position: np.ndarray
    centre_nm: np.ndarray
    theta_rad: np.ndarray
    camera_shift_nm: np.ndarray
    camera_theta_rad: np.ndarray
    fraction: np.ndarray
    transients: pd.DataFrame
    observed_nm: np.ndarray
    photons: np.ndarray
    sigma_nm: np.ndarray
    field_shape_px: tuple[int, int]
    body_nm: np.ndarray
    reference_nm: np.ndarray


def draw_scene(params: SimulationParameters) -> Scene:
    """The scene, motion and camera-frame motion of an experiment, drawn from ``params.seed``.

    The scene is built in coordinates with y up, where the angles are counter-clockwise on
    screen, placed in the field and then turned into the image's coordinates (y down).
    """
    p = params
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
    return Scene(
        frame,
        position,
        centre,
        theta,
        camera_shift,
        camera_theta,
        fraction,
        transients,
        all_obs,
        photons,
        sigma_nm,
        field_shape_px,
        body,
        reference,
    )
