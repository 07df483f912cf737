"""The precision a design will reach, before it is built or from a run already measured (``napari-mems-kin plan``).

The paper's third improvement: choose the constellation (particle count, brightness, size), the
optics and the number of positions so that the motion wanted is measured to the precision
wanted. A described design is predicted from the physics the analysis itself uses:

- each particle's localization precision by eq. (1) (Mortensen's form) from its photons, the
  background photons per pixel, the PSF's sigma and the pixel size; unequal particles (``photon_ratio``)
  with the simulator's log-spaced factors;
- the device's centroid per axis and frame with the registration's inverse-variance weights,
  ``1 / sum(1 / sigma_i^2)``, and its orientation ``1 / sqrt(sum r_i^2 / sigma_i^2)`` with every
  particle at the constellation's RMS radius ``r``; the pose is the plain centroid, which unequal
  weights reach through the rotation, over a lever of expected square ``r^2 sum (w_i / W - 1/n)^2``;
- the stage's jitter per axis and frame added in quadrature, or, with references, removed and
  the references' own centroid noise added instead (translation-only correction, the default);
- a rest pair's and a step's noise ``sqrt(2)`` times a frame's, the paper's 2-D step uncertainty
  ``sqrt(2 sigma_x^2 + 2 sigma_y^2)``;
- the smallest single step told from noise at a 5 % two-sided false-alarm rate with 95 % power,
  ``(z_0.975 + z_0.95) sqrt(2) sigma_along``;
- the positions that give a target standard error of the mean step, ``n = omega / SE^2`` with the
  steps' long-run variance ``omega = tau^2 (1 + phi) / (1 - phi) + 2 sigma_along^2`` (the
  actuator's SD ``tau`` and step-to-step persistence ``phi``, plus each step's measurement noise),
  and of the curvature, ``n = (w^2 + 2 sigma_theta^2) / (SE^2 mean_step^2)`` with the orientation's
  random walk ``w`` per step.

From a measured run (``--from DIR``, a folder written by ``analyze``) the measured uncertainties
are taken as they are, and the positions needed scale the measured standard errors:
``n = n_steps (SE / target)^2``.

Which term dominates is stated: shot noise, stage jitter (or the references' noise that replaces
it), or too few particles (shot noise dominating with fewer than :data:`FEW_PARTICLES`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
from scipy import stats

from .errors import InputError
from .localization.precision import localization_precision

__all__ = ["FEW_PARTICLES", "Design", "plan_design", "plan_from_summary", "plan_run"]

#: Shot noise dominating over fewer particles than this is "too few particles".
FEW_PARTICLES = 6
#: z quantiles of a 5 % two-sided test with 95 % power.
DETECTION_Z = float(stats.norm.ppf(0.975) + stats.norm.ppf(0.95))


@dataclass(frozen=True)
class Design:
    """A device, its optics and its run, as ``plan`` predicts them. Lengths in nm, angles in urad.

    Attributes
    ----------
    n_particles : int
        Fluorescent particles on the device.
    photons : float
        Detected photons per particle and frame (the geometric mean when ``photon_ratio`` > 1).
    photon_ratio : float
        Brightest over dimmest particle (log-spaced factors, as the simulator makes them).
    constellation_rms_radius_nm : float
        RMS distance of the particles from their centroid, nm (a disc of diameter D: ``D / sqrt(8)``).
    background_photons : float
        Background photons per pixel and frame.
    pixel_size_nm, sigma_nm : float
        Pixel pitch in the object plane and the PSF's Gaussian sigma, nm.
    jitter_nm : float
        The stage's jitter per axis and frame, nm.
    rotation_jitter_urad : float
        The stage's rotation jitter per frame, urad.
    n_reference : int
        Reference particles on the substrate (0: none; the jitter then stays in the poses).
    reference_photons : float or None
        Their photons per frame (None: as the device's).
    frames_per_position : int
        Frames at each position (2 or more gives rest pairs).
    step_nm, step_sd_nm, step_autocorrelation : float
        The actuator's mean step, its SD and its lag-1 autocorrelation (for the positions needed).
    rotation_walk_urad : float
        SD of the orientation's random walk per step, urad (for the curvature's positions).
    """

    n_particles: int = 10
    photons: float = 257000.0
    photon_ratio: float = 1.0
    constellation_rms_radius_nm: float = 5300.0
    background_photons: float = 15.0
    pixel_size_nm: float = 46.82
    sigma_nm: float = 160.0
    jitter_nm: float = 0.0
    rotation_jitter_urad: float = 0.0
    n_reference: int = 0
    reference_photons: float | None = None
    frames_per_position: int = 2
    step_nm: float = 47.3
    step_sd_nm: float = 10.6
    step_autocorrelation: float = 0.0
    rotation_walk_urad: float = 0.0

    def __post_init__(self) -> None:
        checks = (
            (self.n_particles >= 1, "n_particles must be 1 or more"),
            (self.photons > 0, "photons must be positive"),
            (self.photon_ratio >= 1, "photon_ratio must be 1 or more"),
            (self.constellation_rms_radius_nm >= 0, "constellation_rms_radius_nm must be 0 or more"),
            (self.background_photons >= 0, "background_photons must be 0 or more"),
            (self.pixel_size_nm > 0 and self.sigma_nm > 0, "pixel_size_nm and sigma_nm must be positive"),
            (self.jitter_nm >= 0 and self.rotation_jitter_urad >= 0, "the jitters must be 0 or more"),
            (self.n_reference >= 0, "n_reference must be 0 or more"),
            (self.frames_per_position >= 1, "frames_per_position must be 1 or more"),
            (
                self.step_sd_nm >= 0 and self.rotation_walk_urad >= 0,
                "step_sd_nm and rotation_walk_urad must be 0 or more",
            ),
            (-1 < self.step_autocorrelation < 1, "step_autocorrelation must lie between -1 and 1"),
        )
        for ok, message in checks:
            if not ok:
                raise InputError(f"design: {message}")

    @classmethod
    def from_mapping(cls, values: dict) -> Design:
        """A design from a mapping of its field names (JSON, YAML or flags); unknown names refused."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise InputError(
                f"design: unknown field(s) {', '.join(unknown)}; the fields are {', '.join(sorted(names))}"
            )
        try:
            return cls(**values)
        except TypeError as error:
            raise InputError(f"design: {error}") from None


def _photon_factors(n: int, ratio: float) -> np.ndarray:
    """The simulator's brightness factors: ``ratio ** linspace(-1/2, 1/2, n)`` (1 for one particle)."""
    return np.ones(1) if n == 1 else ratio ** np.linspace(-0.5, 0.5, n)


def _per_particle(design: Design, n: int, photons: float) -> np.ndarray:
    """Eq. (1) for each of ``n`` particles, nm."""
    return np.asarray(
        localization_precision(
            design.sigma_nm,
            design.pixel_size_nm,
            photons * _photon_factors(n, design.photon_ratio),
            design.background_photons,
        ),
        np.float64,
    )


def _positions(omega: float, target: float | None, scale: float = 1.0) -> float | None:
    """Positions (steps) for a target SE: ``omega / (target scale)^2``, rounded up; None without a target."""
    if target is None:
        return None
    if not target > 0:
        raise InputError("a target standard error must be positive")
    return float(math.ceil(omega / (target * scale) ** 2))


def _dominant(shot: float, stage: float, n_particles: int, stage_name: str) -> str:
    if stage > shot:
        return stage_name
    return "too few particles" if n_particles < FEW_PARTICLES else "shot noise"


def plan_design(
    design: Design, target_step_se_nm: float | None = None, target_curvature_se_rad_per_mm: float | None = None
) -> dict:
    """The uncertainties ``design`` will reach and the positions its targets need (see the module).

    Returns
    -------
    dict
        ``sigma_x_nm, sigma_y_nm`` (per axis and frame), ``orientation_sd_urad`` (per frame),
        ``displacement_uncertainty_nm`` (the paper's 2-D step uncertainty),
        ``step_distance_uncertainty_nm`` (one step along the path), ``rotation_uncertainty_urad``
        (per step), ``minimum_detectable_step_nm``, ``localization_precision_nm`` (a particle of
        the geometric-mean brightness), ``positions_for_step_se`` and
        ``positions_for_curvature_se`` (None without a target), ``dominant`` (for translation and
        rotation) and ``variances`` (each term's share, nm^2 or urad^2).
    """
    sigma = _per_particle(design, design.n_particles, design.photons)
    shot = float(1.0 / np.sum(1.0 / sigma**2))  # nm^2 per axis, inverse-variance centroid
    if design.n_particles >= 2 and design.constellation_rms_radius_nm > 0:
        rotation_shot = float(1.0 / np.sum(design.constellation_rms_radius_nm**2 / sigma**2)) * 1e12  # urad^2
    else:
        rotation_shot = float("nan")
    if design.n_reference:
        photons = design.photons if design.reference_photons is None else design.reference_photons
        reference = _per_particle(design, design.n_reference, photons)
        stage, stage_name = float(1.0 / np.sum(1.0 / reference**2)), "the references' noise"
    else:
        stage, stage_name = design.jitter_nm**2, "stage jitter"
    orientation = rotation_shot + design.rotation_jitter_urad**2
    # the pose is the plain centroid, reached from the weighted one through the rotation: over a
    # lever whose expected square, particles placed at random, is r^2 sum (w_i / W - 1 / n)^2
    weights = 1.0 / sigma**2
    lever2 = design.constellation_rms_radius_nm**2 * float(np.sum((weights / weights.sum() - 1 / len(sigma)) ** 2))
    turn = lever2 * rotation_shot * 1e-12 / 2 if np.isfinite(rotation_shot) else 0.0  # nm^2 per axis
    per_axis = shot + turn + stage
    sigma_axis = math.sqrt(per_axis)
    step_noise = 2 * per_axis  # one step along the path, nm^2
    omega_step = design.step_sd_nm**2 * (1 + design.step_autocorrelation) / (1 - design.step_autocorrelation)
    omega_step += step_noise
    omega_turn = (design.rotation_walk_urad**2 + 2 * orientation) * 1e-12  # rad^2
    step_mm = design.step_nm * 1e-6
    return {
        "source": "design",
        "design": asdict(design),
        "localization_precision_nm": float(_per_particle(design, 1, design.photons)[0]),
        "sigma_x_nm": sigma_axis,
        "sigma_y_nm": sigma_axis,
        "orientation_sd_urad": math.sqrt(orientation) if np.isfinite(orientation) else float("nan"),
        "displacement_uncertainty_nm": math.sqrt(4 * per_axis),
        "step_distance_uncertainty_nm": math.sqrt(step_noise),
        "rotation_uncertainty_urad": math.sqrt(2 * orientation) if np.isfinite(orientation) else float("nan"),
        "minimum_detectable_step_nm": DETECTION_Z * math.sqrt(step_noise),
        "positions_for_step_se": _positions(omega_step, target_step_se_nm),
        "positions_for_curvature_se": _positions(omega_turn, target_curvature_se_rad_per_mm, step_mm)
        if step_mm > 0 and np.isfinite(omega_turn)
        else None,
        "targets": {"step_se_nm": target_step_se_nm, "curvature_se_rad_per_mm": target_curvature_se_rad_per_mm},
        "dominant": {
            "translation": _dominant(shot, stage, design.n_particles, stage_name),
            "rotation": "too few particles"
            if design.n_particles < 2
            else _dominant(rotation_shot, design.rotation_jitter_urad**2, design.n_particles, "stage rotation jitter"),
        },
        "variances": {
            "shot_noise_nm2": shot,
            "lever_nm2": turn,
            "stage_nm2": stage,
            "rotation_shot_noise_urad2": rotation_shot,
            "rotation_jitter_urad2": design.rotation_jitter_urad**2,
        },
        "notes": [] if design.frames_per_position >= 2 else ["one frame a position: no rest pairs to measure these"],
    }


def plan_from_summary(
    summary: dict, target_step_se_nm: float | None = None, target_curvature_se_rad_per_mm: float | None = None
) -> dict:
    """What a measured run (its ``summary.json``) reached and the positions its targets need: the
    measured standard errors scaled, ``n_steps (SE / target)^2``."""
    n_steps = int(summary.get("n_steps") or 0)

    def value(key: str) -> float:
        """The summary's number (JSON writes NaN as null), NaN where missing."""
        number = summary.get(key)
        return float(number) if isinstance(number, (int, float)) else float("nan")

    def needed(se_key: str, target: float | None) -> float | None:
        se = value(se_key)
        if target is None or not n_steps or not np.isfinite(se):
            return None
        if not target > 0:
            raise InputError("a target standard error must be positive")
        return float(math.ceil(n_steps * (se / target) ** 2))

    sigma = math.hypot(value("sigma_x_nm"), value("sigma_y_nm")) / math.sqrt(2)
    theory = value("centroid_precision_nm")
    measured = sigma**2
    shot = theory**2 if np.isfinite(theory) else float("nan")
    n_device = int(summary.get("n_device_particles") or 0)
    if not np.isfinite(shot):
        dominant = "not known: the camera is uncalibrated, so the shot noise is not predicted"
    else:
        dominant = _dominant(shot, measured - shot, n_device, "stage jitter and other motion between frames")
    along = value("step_distance_uncertainty_nm")
    return {
        "source": "measured run",
        "sigma_x_nm": value("sigma_x_nm"),
        "sigma_y_nm": value("sigma_y_nm"),
        "orientation_sd_urad": value("orientation_sd_urad"),
        "displacement_uncertainty_nm": value("displacement_uncertainty_nm"),
        "step_distance_uncertainty_nm": along,
        "rotation_uncertainty_urad": value("rotation_uncertainty_urad"),
        "minimum_detectable_step_nm": DETECTION_Z * along if np.isfinite(along) else float("nan"),
        "localization_precision_nm": value("localization_precision_nm"),
        "positions_for_step_se": needed("step_mean_se_nm", target_step_se_nm),
        "positions_for_curvature_se": needed("curvature_se_rad_per_mm", target_curvature_se_rad_per_mm),
        "targets": {"step_se_nm": target_step_se_nm, "curvature_se_rad_per_mm": target_curvature_se_rad_per_mm},
        "n_steps": n_steps,
        "dominant": {"translation": dominant},
        "variances": {"measured_nm2": measured, "shot_noise_nm2": shot},
        "notes": [],
    }


def plan_run(folder: Path, **targets) -> dict:
    """:func:`plan_from_summary` of the ``summary.json`` in ``folder`` (written by ``analyze``)."""
    path = Path(folder) / "summary.json"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path} not found; give a folder written by 'analyze'") from None
    except (OSError, UnicodeError, json.JSONDecodeError) as error:
        raise InputError(f"{path} cannot be read as a summary ({error}); give a folder written by 'analyze'") from None
    if not isinstance(summary, dict) or "n_steps" not in summary:
        raise InputError(f"{path} is no analysis summary; give a folder written by 'analyze'")
    return plan_from_summary(summary, **targets)
