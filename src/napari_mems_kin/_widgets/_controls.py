"""Controls made from the parameter model: one per field, kept in step with the shared model.

Each control is chosen from the field's :class:`~napari_mems_kin.config.parameters.Spec`: a check box
for a flag, a combo box for a choice, a spin box for a whole number, and a text field for
everything else (numbers included, so that a value round-trips exactly: a spin box would round
a pixel size of 46.8235 nm to its decimals). A text field is read when editing finishes (Enter
or leaving it) with the same parser as the command line's flag.
"""

from __future__ import annotations

from functools import partial

from magicgui.widgets import CheckBox, ComboBox, Container, LineEdit, SpinBox

from ..config.parameters import Parameters, spec_of
from ..errors import InputError
from ._common import clear_error, in_gui_words, report

_INT_LIMIT = 2**31 - 1  # Qt's spin boxes hold C ints


def control_for(name: str):
    """The magicgui widget for the parameter ``name``, labelled, with its help as tooltip."""
    spec = spec_of(name)
    tooltip = f"{in_gui_words(spec.help)} [{spec.expected()}] ({spec.flag})"
    if spec.kind == "bool":
        widget = CheckBox(text=spec.label)
    elif spec.kind == "choice":
        widget = ComboBox(label=spec.label, choices=list(spec.choices))
    elif spec.kind == "int" and not spec.optional:
        low = int(spec.low) if spec.low is not None else -_INT_LIMIT
        high = min(int(spec.high), _INT_LIMIT) if spec.high is not None else _INT_LIMIT
        widget = SpinBox(label=spec.label, min=low, max=high)
    else:
        widget = LineEdit(label=spec.label)
    widget.tooltip = tooltip
    return widget


class ParameterControls:
    """Controls for some fields of the model's :class:`Parameters`.

    A change in a control replaces the model's parameters (``dataclasses.replace``, checked);
    a value the model refuses is reported in ``status`` and the control shows the model's value
    again. When the model's parameters change (a loaded file, another widget), the controls
    show them.

    Parameters
    ----------
    model : AnalysisModel
    names : sequence of str
        Fields of :class:`Parameters`.
    status : magicgui Label
        Where refusals are reported (also as a napari notification).
    """

    def __init__(self, model, names, status) -> None:
        self.model = model
        self.status = status
        self.widgets = {name: control_for(name) for name in names}
        self.container = Container(widgets=list(self.widgets.values()))
        self._showing = False
        for name, widget in self.widgets.items():
            if isinstance(widget, LineEdit):
                widget.native.editingFinished.connect(partial(self.commit, name))
            else:
                widget.changed.connect(partial(self.commit, name))
        model.changed.connect(self._model_changed)
        # the model outlives a closed dock: stop showing into controls Qt has deleted
        self.container.native.destroyed.connect(lambda *_: model.changed.disconnect(self._model_changed))
        self.show(model.parameters)

    def __getitem__(self, name: str):
        return self.widgets[name]

    def set(self, name: str, value) -> None:
        """Set a control as a user would (typing into a text field, then Enter) and take it in."""
        widget = self.widgets[name]
        if isinstance(widget, LineEdit):
            widget.value = value if isinstance(value, str) else spec_of(name).to_text(value)
            widget.native.editingFinished.emit()
        else:
            widget.value = value

    def value(self, name: str):
        """The control's value as a parameter value (text parsed as on the command line)."""
        widget = self.widgets[name]
        if isinstance(widget, LineEdit):
            return spec_of(name).from_text(name, widget.value)
        return widget.value

    def commit(self, name: str, *_) -> None:
        """Take the control's value into the model (or report why not and show the model's)."""
        if self._showing:
            return
        try:
            value = self.value(name)
            if value != getattr(self.model.parameters, name):
                self.model.update_parameters(**{name: value})
                clear_error(self.status)  # taken: an earlier refusal no longer holds
        except InputError as error:
            report(self.status, error)  # "'pixel size (nm)' (Calibration) = 'abc': expected a number ..."
            self.show(self.model.parameters)

    def show(self, parameters: Parameters) -> None:
        """Show ``parameters`` in the controls without writing them back."""
        self._showing = True
        try:
            for name, widget in self.widgets.items():
                value = getattr(parameters, name)
                widget.value = spec_of(name).to_text(value) if isinstance(widget, LineEdit) else value
        finally:
            self._showing = False

    def _model_changed(self, part: str) -> None:
        if part in ("parameters", "loaded"):
            self.show(self.model.parameters)
