"""What defines a simulated experiment: :class:`SimulationParameters`, the range of each field
(:data:`SIMULATION_SPECS`), their checks together, and the presets (see
:mod:`napari_mems_kin.simulation.simulator` for what the fields mean in the scene).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from typing import Any

from ..config.spec import Spec
from ..errors import InputError

__all__ = ["PRESETS", "REFERENCE_LAYOUTS", "SIMULATION_SPECS", "SimulationParameters", "simulation_parameters"]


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
    sigma_trend_nm_per_frame: float = 0.0
    """Focus drift: every PSF sigma grows by this much per frame, nm (linear in the frame)."""
    distortion_k1: float = 0.0
    """Radial distortion of the image: a point at ``d`` px from the field's middle is imaged at
    ``d (1 + k1 rho^2 + k2 rho^4)``, ``rho = |d| /`` the half-diagonal (the grid's model,
    :func:`~napari_mems_kin.calibration.lattice.radial_distortion_px`)."""
    distortion_k2: float = 0.0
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
    "sigma_trend_nm_per_frame": _spec("float", -1e3, 1e3, "nm"),
    "distortion_k1": _spec("float", -0.2, 0.2),
    "distortion_k2": _spec("float", -0.2, 0.2),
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
    need(
        p.sigma_nm + p.sigma_trend_nm_per_frame * (p.n_frames - 1) > 0,
        f"sigma_trend_nm_per_frame = {p.sigma_trend_nm_per_frame}: the PSF would shrink to nothing by the last frame",
    )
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
    need(
        p.jitter_nm >= 0 and p.rotation_jitter_urad >= 0 and p.drift_random_walk_nm >= 0 and p.device_rocking_urad >= 0,
        "jitter, rotation jitter, device rocking and drift random walk are standard deviations: 0 or more",
    )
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
        need(
            len(p.field_shape_px) == 2 and min(p.field_shape_px) >= 1,
            "field_shape_px is (height, width) in pixels, both at least 1",
        )
    _check_particles(p, need)
    _check_references(p, need)


def _check_particles(p: SimulationParameters, need: Any) -> None:
    """The particles' spread of photons and widths, and the field's gradients."""
    need(
        math.isfinite(p.photon_ratio) and p.photon_ratio >= 1,
        f"photon_ratio = {p.photon_ratio}: the brightest to dimmest particle's photons, 1 or more",
    )
    need(
        0 <= p.sigma_spread < 1,
        f"sigma_spread = {p.sigma_spread}: a fraction of sigma_nm, 0 <= s < 1 (widths stay positive)",
    )
    for name in ("illumination_gradient", "background_gradient"):
        g = getattr(p, name)
        need(-1 <= g <= 1, f"{name} = {g}: a relative change at the field's edges, -1 to 1 (photons stay 0 or more)")


def _check_references(p: SimulationParameters, need: Any) -> None:
    """The references' layout."""
    need(
        p.reference_layout in REFERENCE_LAYOUTS,
        f"reference_layout = {p.reference_layout!r}: choose one of {', '.join(REFERENCE_LAYOUTS)}",
    )
    need(p.reference_band_nm >= 0, "reference_band_nm must be 0 or more")
    need(p.reference_cluster_diameter_nm >= 0, "reference_cluster_diameter_nm must be 0 or more")
    if p.reference_layout == "cluster" and p.n_reference:
        clearance = (p.constellation_diameter_nm + p.reference_cluster_diameter_nm) / 2
        need(
            p.reference_distance_nm >= clearance,
            f"reference_distance_nm = {p.reference_distance_nm:g}: the cluster would overlap the "
            f"constellation; give at least {clearance:g} nm (the two disks' radii)",
        )
