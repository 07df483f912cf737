"""One parameter's description: its kind, unit, range, help, flag and label, and how its values are checked.

A :class:`Spec` checks a value from any door (Python, JSON, a flag's text, a widget's field)
into its canonical form, or refuses it with one :class:`~napari_mems_kin.errors.InputError`
that names the parameter, its unit and its range. :class:`~napari_mems_kin.config.parameters.Parameters`
holds one Spec per field; the simulator's parameters use the same class.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["Spec", "jsonable"]

_NONE_WORDS = ("", "none", "null", "off")


@dataclass(frozen=True)
class Spec:
    """What one parameter is: its kind, unit, range and how users see it.

    Attributes
    ----------
    kind : str
        ``float``, ``int``, ``bool``, ``choice``, ``frames`` (a ``FIRST:LAST`` range), ``phase``
        (``auto`` or a frame index), ``region`` (a rectangle ``X0,Y0,X1,Y1`` or a polygon),
        ``regions`` (several), ``bodies`` (named regions, ``NAME=X0,Y0,X1,Y1``), ``name`` (a body's
        name), ``path`` (a file's path), ``pairs`` (pairs of names, ``A:B``) or ``fits`` (fits
        identified by frame and ROI); the simulator's parameters also use ``pair`` (two numbers),
        ``shape`` (two whole numbers) and ``indices`` (a list of whole numbers), each element in the
        range.
    group : str
        One of :data:`GROUPS`.
    help : str
        One sentence for ``--help`` and the widgets' tooltips.
    flag : str
        The command line's flag, e.g. ``--k``.
    label : str
        The widget's label.
    widget : str
        The part of the workspace that shows it: ``calibration``, ``detect``, ``fit``,
        ``constellation``, ``inspector`` or ``trajectory``.
    unit : str
        ``nm``, ``px``, ``ADU``, ... (empty for pure numbers).
    low, high : float or None
        The range; ``low_open``/``high_open`` make an end exclusive.
    choices : tuple
        The allowed values of a ``choice``.
    optional : bool
        Whether None (JSON null, ``none`` on the command line) is allowed.
    """

    kind: str
    group: str
    help: str
    flag: str
    label: str
    widget: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    optional: bool = False

    # -- describing --------------------------------------------------------------------------

    def range_text(self) -> str:
        """The range as a user reads it, e.g. ``0 < value <= 1e+05 nm``."""
        if self.kind == "choice":
            return "one of " + ", ".join(str(c) for c in self.choices)
        unit = f" {self.unit}" if self.unit else ""
        if self.low is None and self.high is None:
            return f"any finite value{unit}" if self.kind == "float" else ""
        low = "" if self.low is None else f"{_shown(self.low)} {'<' if self.low_open else '<='} "
        high = "" if self.high is None else f" {'<' if self.high_open else '<='} {_shown(self.high)}"
        return f"{low}value{high}{unit}"

    def expected(self) -> str:
        """What a value must be, for messages: type, unit and range."""
        base = {
            "float": "a number",
            "int": "a whole number",
            "bool": "true or false",
            "choice": "",
            "frames": "a frame range FIRST:LAST (JSON [first, last])",
            "phase": "auto or a frame index 0, 1, ... below frames_per_position",
            "region": "a rectangle X0,Y0,X1,Y1 in pixels of the frame roi_frame names (none: each track's first "
            "position), or a polygon [[x, y], ...]",
            "regions": "a list of rectangles [X0, Y0, X1, Y1] or polygons [[x, y], ...] in pixels",
            "fits": "a list of fits [frame, roi_x0, roi_y0, roi_x1, roi_y1]",
            "bodies": "named regions NAME=X0,Y0,X1,Y1 (or NAME=[[x, y], ...]) in pixels; JSON {name: region}",
            "name": "a body's name (letters, digits, _ and -)",
            "path": "a file's path",
            "pairs": "pairs of body names A:B; JSON [[a, b], ...]",
            "pair": "a pair [a, b] of numbers, each",
            "shape": "a pair [height, width] of whole numbers, each",
            "indices": "a list of whole numbers, each",
        }[self.kind]
        parts = [p for p in (base, self.range_text()) if p]
        text = ", ".join(parts)
        return text + (", or null" if self.optional else "")

    # -- checking ----------------------------------------------------------------------------

    def check(self, name: str, value: Any) -> Any:
        """``value`` (from Python or JSON) in its canonical form, or an InputError.

        Canonical forms are hashable: tuples for ranges, regions and fit lists, ints for whole
        numbers, floats for numbers.
        """
        if value is None:
            if self.optional:
                return None
            self._refuse(name, value)
        try:
            return getattr(self, f"_check_{self.kind}")(name, value)
        except (TypeError, ValueError, OverflowError) as error:
            if isinstance(error, InputError):
                raise
            self._refuse(name, value)

    def _refuse(self, name: str, value: Any, why: str = "") -> None:
        shown = (
            "null"
            if value is None
            else repr(value)
            if not isinstance(value, (list, tuple, dict)) or len(repr(value)) < 80
            else f"{type(value).__name__} of {len(value)}"
        )
        raise InputError(f"{name} = {shown}: expected {self.expected()}{'; ' + why if why else ''}", name)

    def _number(self, name: str, value: Any) -> float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            self._refuse(name, value)
        number = float(value)
        if not math.isfinite(number):
            self._refuse(name, value)
        if self.low is not None and (number < self.low or (self.low_open and number == self.low)):
            self._refuse(name, value)
        if self.high is not None and (number > self.high or (self.high_open and number == self.high)):
            self._refuse(name, value)
        return number

    def _check_float(self, name: str, value: Any) -> float:
        return self._number(name, value)

    def _check_int(self, name: str, value: Any) -> int:
        number = self._number(name, value)
        if not number.is_integer():
            self._refuse(name, value)
        return int(value) if isinstance(value, (int, np.integer)) else int(number)  # exact beyond 2^53

    def _check_bool(self, name: str, value: Any) -> bool:
        if not isinstance(value, (bool, np.bool_)):
            self._refuse(name, value)
        return bool(value)

    def _check_choice(self, name: str, value: Any) -> Any:
        for choice in self.choices:
            if (
                isinstance(choice, int)
                and not isinstance(value, (bool, np.bool_))
                and isinstance(value, (int, float, np.number))
                and value == choice
            ):
                return choice
            if isinstance(choice, str) and value == choice:
                return choice
        self._refuse(name, value)

    def _check_frames(self, name: str, value: Any) -> tuple[int, int | None]:
        if isinstance(value, (str, bytes)) or len(value) != 2:
            self._refuse(name, value)
        first, last = value
        whole = Spec("int", self.group, "", "", "", "", low=-1e12, high=1e12)
        first = whole.check(name, first)
        last = None if last is None else whole.check(name, last)
        return (first, last)

    def _check_phase(self, name: str, value: Any) -> str | int:
        if value == "auto":
            return "auto"
        return Spec("int", self.group, "", "", "", "", low=0, high=1e6).check(name, value)

    def _check_region(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes, Mapping)) or len(value) < 3:
            self._refuse(name, value)
        coordinate = Spec("float", self.group, "", "", "", "", low=-1e9, high=1e9)
        if len(value) == 4 and all(np.ndim(v) == 0 for v in value):
            x0, y0, x1, y1 = (coordinate.check(name, v) for v in value)
            if not (x1 > x0 and y1 > y0):
                self._refuse(name, value, "a rectangle needs X1 > X0 and Y1 > Y0")
            return (x0, y0, x1, y1)
        vertices = []
        for vertex in value:
            if isinstance(vertex, (str, bytes, Mapping)) or np.ndim(vertex) != 1 or len(vertex) != 2:
                self._refuse(name, value)
            vertices.append(tuple(coordinate.check(name, v) for v in vertex))
        return tuple(vertices)

    def _check_regions(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes, Mapping)):
            self._refuse(name, value)
        one = dataclasses.replace(self, kind="region", optional=False)
        return tuple(one.check(name, region) for region in value)

    def _check_name(self, name: str, value: Any) -> str:
        if not isinstance(value, str) or not _is_name(value):
            self._refuse(name, value)
        return value

    def _check_path(self, name: str, value: Any) -> str:
        if not isinstance(value, str) or not value.strip() or "\0" in value:
            self._refuse(name, value)
        return value

    def _check_bodies(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes)):
            self._refuse(name, value)
        items = list(value.items()) if isinstance(value, Mapping) else list(value)
        one = dataclasses.replace(self, kind="region", optional=False)
        out, seen = [], set()
        for item in items:
            if isinstance(item, (str, bytes, Mapping)) or len(item) != 2:
                self._refuse(name, value, "each body is a name and a region")
            body, region = item
            body = self._check_name(name, body)
            if body in seen:
                self._refuse(name, value, f"the body {body!r} is named twice")
            seen.add(body)
            out.append((body, one.check(name, region)))
        return tuple(out)

    def _check_pairs(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes, Mapping)):
            self._refuse(name, value)
        out = []
        for pair in value:
            if isinstance(pair, (str, bytes, Mapping)) or len(pair) != 2:
                self._refuse(name, value, "each is a pair of body names A:B")
            a, b = (self._check_name(name, v) for v in pair)
            if a == b:
                self._refuse(name, value, f"{a}:{b} names one body twice")
            out.append((a, b))
        return tuple(dict.fromkeys(out))

    def _check_fits(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes, Mapping)):
            self._refuse(name, value)
        index = Spec("int", self.group, "", "", "", "", low=0, high=1e12)
        keys = []
        for fit in value:
            if isinstance(fit, (str, bytes, Mapping)) or len(fit) != 5:
                self._refuse(name, value, "each fit is [frame, roi_x0, roi_y0, roi_x1, roi_y1]")
            keys.append(tuple(index.check(name, v) for v in fit))
        return tuple(sorted(set(keys)))

    def _check_pair(self, name: str, value: Any) -> tuple[float, float]:
        if isinstance(value, (str, bytes, Mapping)) or len(value) != 2:
            self._refuse(name, value)
        return tuple(self._number(name, v) for v in value)

    def _check_shape(self, name: str, value: Any) -> tuple[int, int]:
        if isinstance(value, (str, bytes, Mapping)) or len(value) != 2:
            self._refuse(name, value)
        return tuple(self._check_int(name, v) for v in value)

    def _check_indices(self, name: str, value: Any) -> tuple[int, ...]:
        if isinstance(value, (str, bytes, Mapping)) or np.ndim(value) != 1:
            self._refuse(name, value)
        return tuple(self._check_int(name, v) for v in value)

    # -- text (command line and the widgets' text fields) -------------------------------------

    def from_text(self, name: str, text: str) -> Any:
        """A value typed as text (a flag's argument, a widget's text field), checked."""
        text = text.strip()
        if self.optional and text.lower() in _NONE_WORDS:
            return None
        if self.kind in ("float", "int"):
            try:
                number = float(text)
            except ValueError:
                self._refuse(name, text)
            return self.check(name, int(number) if self.kind == "int" and number.is_integer() else number)
        if self.kind == "bool":
            words = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}
            if text.lower() not in words:
                self._refuse(name, text)
            return words[text.lower()]
        if self.kind == "choice":
            return self.check(name, next((c for c in self.choices if str(c) == text), text))
        if self.kind == "frames":
            first, sep, last = text.partition(":")
            if not sep:
                self._refuse(name, text)
            try:
                return self.check(name, (int(first) if first else 0, int(last) if last else None))
            except ValueError:
                self._refuse(name, text)
        if self.kind == "phase":
            return self.check(name, text if text == "auto" else self._int_text(name, text))
        if self.kind in ("name", "path"):
            return self.check(name, text)
        if self.kind in ("bodies", "pairs") and text[:1] in ("[", "{"):
            try:
                return self.check(name, json.loads(text))
            except (json.JSONDecodeError, RecursionError):
                self._refuse(name, text)
        if self.kind == "bodies":  # NAME=REGION separated by ';'
            return self.check(name, [self._named_region(name, part) for part in _split_parts(text)])
        if self.kind == "pairs":  # A:B separated by ';' or ','
            pairs = [part.split(":") for part in text.replace(",", ";").split(";") if part.strip()]
            return self.check(name, [[v.strip() for v in pair] for pair in pairs])
        if text.startswith("["):  # regions, fits: JSON
            try:
                return self.check(name, json.loads(text))
            except (json.JSONDecodeError, RecursionError):
                self._refuse(name, text)
        if self.kind in ("regions", "fits"):  # rectangles or fits separated by ';'
            return self.check(name, [self._numbers(name, part) for part in text.split(";") if part.strip()])
        return self.check(name, self._numbers(name, text))

    def _named_region(self, name: str, text: str) -> tuple:
        body, sep, region = text.partition("=")
        if not sep:
            self._refuse(name, text, "give NAME=X0,Y0,X1,Y1")
        region = region.strip()
        if region.startswith("["):
            try:
                return (body.strip(), json.loads(region))
            except (json.JSONDecodeError, RecursionError):
                self._refuse(name, text)
        return (body.strip(), self._numbers(name, region))

    def _int_text(self, name: str, text: str) -> int:
        try:
            return int(text)
        except ValueError:
            self._refuse(name, text)

    def _numbers(self, name: str, text: str) -> list[float]:
        """Comma-separated numbers, e.g. ``X0,Y0,X1,Y1``."""
        try:
            return [float(v) for v in text.split(",")]
        except ValueError:
            self._refuse(name, text)

    def to_text(self, value: Any) -> str:
        """``value`` as :meth:`from_text` reads it back."""
        if value is None:
            return "none"
        if self.kind == "frames":
            first, last = value
            return f"{first}:{'' if last is None else last}"
        if self.kind == "bodies":
            return json.dumps({body: jsonable(region) for body, region in value})
        if self.kind == "pairs":
            return "; ".join(f"{a}:{b}" for a, b in value)
        if self.kind in ("region", "regions", "fits"):
            return json.dumps(jsonable(value))
        if self.kind == "float":
            return repr(float(value))
        return str(value).lower() if self.kind == "bool" else str(value)


def _is_name(text: str) -> bool:
    return bool(text) and len(text) <= 64 and all(c.isalnum() or c in "_-" for c in text)


def _split_parts(text: str) -> list[str]:
    """``NAME=REGION`` parts separated by ';' outside brackets (a polygon's JSON holds none)."""
    return [part.strip() for part in text.split(";") if part.strip()]


def _shown(number: float) -> str:
    """A range's end as a user reads it: ``%g``, or in full a whole number that ``%g`` would round."""
    if float(number).is_integer() and float(f"{number:g}") != number:
        return str(int(number))
    return f"{number:g}"


def jsonable(value: Any) -> Any:
    """``value`` as JSON holds it: dicts, tuples as lists, numpy scalars as Python's, NaN and inf as null."""
    if isinstance(value, Mapping):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value
