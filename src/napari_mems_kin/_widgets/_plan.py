"""Plan: the precision a design will reach, or what the run just analysed reached, and the positions a target needs.

The numbers are :mod:`napari_mems_kin.plan`'s (the same as ``napari-mems-kin plan``); a prediction
takes milliseconds, so it runs on the GUI thread.
"""

from __future__ import annotations

from dataclasses import fields

from magicgui.widgets import ComboBox, Container, FloatSpinBox, PushButton, SpinBox

from ..errors import InputError
from ..plan import Design, plan_design, plan_from_summary
from ._common import report, wrapping_label

#: design field -> (label, minimum, maximum, step)
DESIGN_CONTROLS = {
    "n_particles": ("particles", 1, 1000, 1),
    "photons": ("photons / particle / frame", 1.0, 1e9, 1000.0),
    "photon_ratio": ("brightest / dimmest", 1.0, 1e4, 1.0),
    "constellation_rms_radius_nm": ("constellation RMS radius (nm)", 0.0, 1e6, 100.0),
    "background_photons": ("background (photons / px)", 0.0, 1e7, 1.0),
    "pixel_size_nm": ("pixel (nm)", 1.0, 1e5, 1.0),
    "sigma_nm": ("PSF σ (nm)", 1.0, 1e5, 10.0),
    "jitter_nm": ("stage jitter (nm / axis / frame)", 0.0, 1e5, 0.1),
    "n_reference": ("reference particles", 0, 1000, 1),
    "frames_per_position": ("frames per position", 1, 100, 1),
    "step_sd_nm": ("step SD (nm)", 0.0, 1e6, 1.0),
    "step_autocorrelation": ("step autocorrelation", -0.99, 0.99, 0.05),
    "step_nm": ("mean step (nm)", 0.0, 1e6, 1.0),
    "rotation_walk_urad": ("orientation walk / step (µrad)", 0.0, 1e7, 10.0),
}
SOURCES = ("a described design", "the run analysed")


def plan_text(plan: dict) -> str:
    """The prediction in a few lines: uncertainties, the minimum detectable step, positions, what dominates."""

    def number(key: str, unit: str, digits: str = ".3g") -> str:
        value = plan.get(key)
        return "—" if value is None or value != value else f"{value:{digits}} {unit}"

    lines = [
        f"σx, σy per frame: {number('sigma_x_nm', 'nm')}, {number('sigma_y_nm', 'nm')}",
        f"σθ per frame: {number('orientation_sd_urad', 'µrad')}",
        f"2-D step uncertainty: {number('displacement_uncertainty_nm', 'nm')}; "
        f"along the path: {number('step_distance_uncertainty_nm', 'nm')}",
        f"minimum detectable single step (5 % false alarms, 95 % power): {number('minimum_detectable_step_nm', 'nm')}",
    ]
    targets = plan.get("targets") or {}
    for key, target, unit, what in (
        ("positions_for_step_se", targets.get("step_se_nm"), "nm", "mean step"),
        ("positions_for_curvature_se", targets.get("curvature_se_rad_per_mm"), "rad/mm", "curvature"),
    ):
        if target is not None:
            value = plan.get(key)
            lines.append(
                f"positions for a {what} SE of {target:g} {unit}: " + ("—" if value is None else f"{value:.0f}")
            )
    dominant = plan.get("dominant") or {}
    lines.append("dominant: " + "; ".join(f"{k} {v}" for k, v in dominant.items()))
    lines.extend(plan.get("notes") or [])
    return "\n".join(lines)


class PlanPanel:
    """The Plan group of the Trajectory tab: a design's fields (or the run analysed), targets, Predict.

    Attributes
    ----------
    container : magicgui Container
        What the Trajectory tab shows.
    controls : dict of str to widget
        One per :data:`DESIGN_CONTROLS` entry.
    output : magicgui Label
        The prediction (:func:`plan_text`).
    """

    def __init__(self, model) -> None:
        self.model = model
        self.source = ComboBox(label="plan from", choices=SOURCES, value=SOURCES[0])
        defaults = {f.name: f.default for f in fields(Design)}
        self.controls = {}
        for name, (label, low, high, step) in DESIGN_CONTROLS.items():
            kind = SpinBox if isinstance(step, int) else FloatSpinBox
            self.controls[name] = kind(label=label, min=low, max=high, step=step, value=defaults[name])
        self.target_step = FloatSpinBox(
            label="target SE of the mean step (nm, 0: none)", min=0.0, max=1e6, step=0.01, value=0.1
        )
        self.target_curvature = FloatSpinBox(
            label="target SE of the curvature (rad/mm, 0: none)", min=0.0, max=1e6, step=0.01, value=0.0
        )
        self.button = PushButton(text="Predict")
        self.output = wrapping_label("")
        self.design_box = Container(widgets=list(self.controls.values()))
        self.container = Container(
            widgets=[self.source, self.design_box, self.target_step, self.target_curvature, self.button, self.output]
        )
        self.button.changed.connect(self.predict)
        self.source.changed.connect(self._source_changed)

    def _source_changed(self, *_) -> None:
        self.design_box.visible = self.source.value == SOURCES[0]

    def design(self) -> Design:
        return Design.from_mapping({name: control.value for name, control in self.controls.items()})

    def predict(self, *_) -> dict | None:
        """The prediction shown, or None (with the reason in the output) if there is nothing to plan from."""
        targets = {
            "target_step_se_nm": self.target_step.value or None,
            "target_curvature_se_rad_per_mm": self.target_curvature.value or None,
        }
        try:
            if self.source.value == SOURCES[1]:
                if self.model.result is None:
                    raise InputError("no analysis yet: press Analyze first, or plan from a described design")
                plan = plan_from_summary(self.model.view.summary, **targets)
            else:
                plan = plan_design(self.design(), **targets)
        except InputError as error:
            report(self.output, error)
            return None
        self.output.value = plan_text(plan)
        return plan
