"""Steps 1-3 of the method: detection (threshold and area opening), the analytic seed of eq. (4),
the batched fit of eq. (3), the precision of eq. (1)-(2), and the localization table.
"""

from .._lazy import lazy_exports

#: Each public name and the module it lives in.
_WHERE = {
    "FrameDetection": "detection",
    "Workspace": "detection",
    "detect_frame": "detection",
    "frame_levels": "detection",
    "median_in_place": "detection",
    "native_frame": "detection",
    "threshold": "detection",
    "STATUS_NAMES": "fit",
    "fit_ragged": "fit",
    "fit_rois": "fit",
    "model_image": "fit",
    "standard_errors": "fit",
    "as_frames": "localizer",
    "fit_images": "localizer",
    "frame_range": "localizer",
    "iter_batches": "localizer",
    "localize": "localizer",
    "localize_parameters": "localizer",
    "localize_stack": "localizer",
    "displacement_precision": "precision",
    "localization_precision": "precision",
    "unchecked_precision": "precision",
    "EXTRA_COLUMNS": "schema",
    "FIT_KEY_COLUMNS": "schema",
    "LOCALIZATION_COLUMNS": "schema",
    "RESULT_LOCALIZATION_COLUMNS": "schema",
    "concat_localizations": "schema",
    "empty_localizations": "schema",
    "fit_key": "schema",
    "default_initial": "seed",
    "eq4": "seed",
    "eq4_sigma": "seed",
    "initial_estimate": "seed",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__ = sorted(_WHERE)
