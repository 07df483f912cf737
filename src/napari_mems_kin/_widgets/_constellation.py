"""Bodies (the Constellation tab): every rigid body the analysis found, in a table, and the
regions that name them: the device, the references (the substrate), or any body by name.

A row of the table selects its body: its tracks are ringed on the canvas and the plots and the
Trajectory summary follow it. A body can be named, merged with others, made the substrate, or
drawn anew; each becomes a named region (``--body NAME=REGION``: the convex hull of its
particles on the frame the regions are read on) and the analysis runs again.
"""

from __future__ import annotations

import numpy as np
from magicgui.widgets import Container, LineEdit, PushButton
from qtpy.QtGui import QColor
from qtpy.QtWidgets import QAbstractItemView, QTableWidget, QTableWidgetItem, QVBoxLayout, QWidget
from scipy.spatial import ConvexHull, QhullError

from ..config.parameters import Parameters, spec_of
from ..errors import InputError
from ..kinematics.tracks import in_region, region_positions
from ._common import (
    Job,
    Redraw,
    announce,
    body_colours,
    current_frame,
    image_placement,
    place_layer,
    report,
    show_tracks,
    tracks_legend,
    wrapping_label,
)
from ._controls import ParameterControls
from ._model import get_model

SELECTION_LAYER = "constellation selection"
#: the layer that rings the selected body's fits
BODY_LAYER = "selected body"
#: the Bodies table's columns and the bodies.csv column each shows
BODY_TABLE_COLUMNS = (
    ("", None),
    ("body", "body"),
    ("role", "role"),
    ("particles", "particles"),
    ("travel (nm)", "travel_nm"),
    ("p-value", "p_value"),
    ("min. step (nm)", "minimum_detectable_step_nm"),
)
#: the parameters this widget shows and sets: the device and reference regions
PARAMETER_NAMES = tuple(Parameters.names_for_widget("constellation"))


def _px(value) -> float:
    """A region's coordinate, to 0.1 px: what a hand drew or a hull grew holds no finer place, and
    the region fields stay readable."""
    return round(float(value), 1)


def shape_regions(layer) -> list[list[tuple[float, float]]]:
    """The shapes of a Shapes layer as polygons of (x, y) pixel vertices (their last two axes), to 0.1 px."""
    return [[(_px(v[-1]), _px(v[-2])) for v in shape] for shape in layer.data]


def _frames_text(frames) -> str:
    frames = [str(f) for f in sorted(frames)]
    return frames[0] if len(frames) == 1 else ", ".join(frames[:-1]) + " and " + frames[-1]


def shape_frame(layer) -> int | None:
    """The frame the shapes of a (frame, y, x) Shapes layer were drawn on (their vertices' first
    data coordinate, rounded); None for a 2-D layer.

    Raises
    ------
    InputError
        If the shapes lie on several frames.
    """
    if layer.ndim < 3 or not len(layer.data):
        return None
    frames = {int(round(float(v[0]))) for shape in layer.data for v in shape}
    if len(frames) > 1:
        raise InputError(
            f"the shapes were drawn on frames {_frames_text(frames)}: draw the device and reference "
            "regions on one frame (or delete the others from 'constellation selection')"
        )
    return frames.pop()


def points_region(xy_px: np.ndarray, pad_px: float = 3.0) -> list[tuple[float, float]]:
    """A polygon around selected points: their convex hull grown by ``pad_px`` (a box for 1-2 points), to 0.1 px."""
    xy = np.asarray(xy_px, np.float64).reshape(-1, 2)
    try:
        hull = xy[ConvexHull(xy).vertices]
        centre = hull.mean(axis=0)
        direction = hull - centre
        length = np.linalg.norm(direction, axis=1, keepdims=True)
        grown = hull + direction / np.where(length > 0, length, 1) * pad_px
        return [(_px(x), _px(y)) for x, y in grown]
    except (QhullError, ValueError):
        (x0, y0), (x1, y1) = xy.min(axis=0) - pad_px, xy.max(axis=0) + pad_px
        x0, y0, x1, y1 = (_px(v) for v in (x0, y0, x1, y1))
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


class ConstellationWidget(QWidget):
    """Draw (rectangle or polygon) or select fit points, then mark them device or reference.

    The selection layer has the fitted image's time axis when it has one, so a shape keeps the
    frame it was drawn on; the regions are then read on that frame (``roi_frame``).
    """

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.help = wrapping_label(
            "Draw on any frame in 'constellation selection' (the regions are read on the "
            "frame they are drawn on),\nor select points of 'fits'."
        )
        self.device_button = PushButton(text="Selection is the device")
        self.reference_button = PushButton(text="Selection holds references")
        self.automatic_button = PushButton(text="Automatic roles")
        self.table = QTableWidget(0, len(BODY_TABLE_COLUMNS))
        self.table.setHorizontalHeaderLabels([title for title, _ in BODY_TABLE_COLUMNS])
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setMinimumHeight(120)
        self.table.setToolTip("the rigid bodies found (bodies.csv); select a row to follow a body")
        self.body_name = LineEdit(label="body name")
        self.body_name.tooltip = "a name for the selected body, or for a body drawn (letters, digits, _ and -)"
        self.new_body_button = PushButton(text="Selection is a body (named)")
        self.rename_button = PushButton(text="Name the selected body")
        self.merge_button = PushButton(text="Merge the selected bodies")
        self.substrate_button = PushButton(text="Make the selected body the substrate")
        self.status = wrapping_label("")
        self.cancel_button = PushButton(text="Cancel")
        self.cancel_button.tooltip = "drop the analysis running (the roles shown stay)"
        self.parameters = ParameterControls(self.model, PARAMETER_NAMES, self.status)
        self.controls = Container(
            widgets=[
                self.help,
                self.device_button,
                self.reference_button,
                Container(widgets=[self.automatic_button, self.cancel_button], layout="horizontal", labels=False),
                self.body_name,
                self.new_body_button,
                self.rename_button,
                self.merge_button,
                self.substrate_button,
            ]
        )
        self.lower = Container(widgets=[self.parameters.container, self.status])
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addWidget(self.table)
        layout.addWidget(self.lower.native)
        layout.addStretch()
        self.device_button.changed.connect(lambda *_: self.mark("device"))
        self.reference_button.changed.connect(lambda *_: self.mark("reference"))
        self.automatic_button.changed.connect(self.automatic)
        self.new_body_button.changed.connect(lambda *_: self.mark("body"))
        self.rename_button.changed.connect(self.rename)
        self.merge_button.changed.connect(self.merge)
        self.substrate_button.changed.connect(self.make_substrate)
        self.table.itemSelectionChanged.connect(self._row_selected)
        role_buttons = [self.device_button, self.reference_button, self.automatic_button, self.new_body_button]
        body_buttons = [self.rename_button, self.merge_button, self.substrate_button]
        self.job = Job(self.status, role_buttons + body_buttons, self.cancel_button)
        self._redraw_bodies = Redraw(self, self._draw_bodies)
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        self.selection_layer()
        if self.model.result is not None:
            self.show_bodies(self.model.result)

    def _draw_bodies(self) -> None:
        if self.model.result is not None:
            self.show_bodies(self.model.result)

    def _has_time(self) -> bool:
        """Whether the fitted image has a time axis (frame, y, x)."""
        name = self.model.image_layer
        return name is not None and name in self.viewer.layers and self.viewer.layers[name].ndim >= 3

    def _model_changed(self, part: str) -> None:
        if part == "result" and self.model.result is not None:
            self._redraw_bodies()
        if part == "localizations":  # draw in the pixels (and frames) of the image that was fitted
            layer = self.selection_layer()
            with_time = self._has_time()
            if layer.ndim != (3 if with_time else 2):
                layer = self._remake_selection_layer(layer, with_time)
            place_layer(layer, image_placement(self.viewer, self.model.image_layer, with_time=with_time))

    def _remake_selection_layer(self, layer, with_time: bool):
        """The selection layer made again with (or without) the time axis, its shapes kept: a 2-D
        shape goes on the frame shown, a 3-D one loses its frame."""
        data, types = [np.asarray(shape, np.float64) for shape in layer.data], list(layer.shape_type)
        if with_time:
            image = self.viewer.layers[self.model.image_layer]
            frame = current_frame(self.viewer, image)
            data = [np.column_stack([np.full(len(shape), float(frame)), shape[:, -2:]]) for shape in data]
        else:
            data = [shape[:, -2:] for shape in data]
        self.viewer.layers.remove(layer)
        return self._add_selection_layer(with_time, data, types)

    def _add_selection_layer(self, with_time: bool, data=None, shape_type=None):
        placement = image_placement(self.viewer, self.model.image_layer, with_time=with_time)
        options = dict(data=data, shape_type=shape_type) if data else {}
        return self.viewer.add_shapes(
            name=SELECTION_LAYER,
            ndim=3 if with_time else 2,
            edge_color="cyan",
            face_color="transparent",
            edge_width=1,
            **options,
            **placement,
        )

    def selection_layer(self):
        """The Shapes layer to draw in (made, with the fitted image's placement and its time axis if it
        has one, if missing)."""
        if SELECTION_LAYER not in self.viewer.layers:
            self._add_selection_layer(self._has_time())
        return self.viewer.layers[SELECTION_LAYER]

    def selected_regions(self) -> tuple[list, int | None]:
        """Drawn shapes, else the selected fit points, as polygons in pixels, and the frame they are on
        (None without a time axis).

        Raises
        ------
        InputError
            For nothing selected, or a selection on several frames.
        """
        shapes = self.selection_layer()
        if len(shapes.data):
            return shape_regions(shapes), shape_frame(shapes)
        if "fits" in self.viewer.layers and self.viewer.layers["fits"].selected_data:
            points = self.viewer.layers["fits"]
            chosen = np.array(sorted(points.selected_data))
            features = points.features.iloc[chosen]
            frame = None
            if self._has_time():
                on = features["frame"].to_numpy() if "frame" in features else np.asarray(points.data)[chosen, 0]
                frames = {int(round(float(f))) for f in on}
                if len(frames) > 1:
                    raise InputError(
                        f"the selected points are on frames {_frames_text(frames)}: select the points "
                        "of one frame (the regions are read on the frame they are drawn on)"
                    )
                frame = frames.pop()
            return [points_region(features[["x_px", "y_px"]].to_numpy())], frame
        raise InputError(
            "nothing selected: draw a rectangle or polygon in 'constellation selection', or select points of 'fits'"
        )

    def _check_one_frame(self, role: str, frame: int | None) -> None:
        """Refuse a selection on another frame than the regions of the other role already set."""
        params = self.model.parameters
        if role == "device":
            other = spec_of("reference_rois").label if params.reference_rois else None
        else:
            other = spec_of("device_roi").label if params.device_roi is not None else None
        if other is None or params.roi_frame == frame:
            return
        what = "device region" if role == "device" else "reference regions"
        label = spec_of("roi_frame").label
        if frame is None:
            fix = f"set '{label}' to none if the '{other}' is in pixels of this image"
        elif params.roi_frame is None:
            fix = f"set '{label}' to {frame} if the '{other}' is in pixels of frame {frame}"
        else:
            fix = f"draw the {what} on frame {params.roi_frame}"

        def on(f):
            return "each track's first position" if f is None else f"frame {f}"

        raise InputError(
            f"the '{other}' is on {on(params.roi_frame)} and this selection is on {on(frame)}: the "
            f"device and the references are read on one frame; {fix}, or press Automatic roles to "
            "start over"
        )

    def mark(self, role: str) -> None:
        """The selection as the device (``device``), as references (``reference``), or as a body named
        in the name field (``body``)."""
        try:
            regions, frame = self.selected_regions()
            self._check_one_frame(role, frame)
            name = self._typed_name() if role == "body" else None
        except InputError as error:
            report(self.status, error)
            return
        previous = self._region_parameters()
        try:
            if role == "device":
                self.model.update_parameters(device_roi=self._one_region(regions, frame, "the device"), roi_frame=frame)
            elif role == "body":
                region = self._one_region(regions, frame, f"the body {name!r}")
                bodies = tuple((n, r) for n, r in self.model.parameters.bodies if n != name)
                self.model.update_parameters(bodies=(*bodies, (name, region)), roi_frame=frame)
            else:
                self.model.update_parameters(reference_rois=regions, roi_frame=frame)
        except InputError as error:
            report(self.status, error)
            return
        # used: the selection is cleared for the next one, its layer and tool still chosen (the tracks
        # drawn would otherwise take the focus); refused: the drawing and the earlier choice stay
        layer = self.selection_layer()
        tool, used = layer.mode, len(layer.data)  # the shapes drawn so far are the ones used

        def then() -> None:
            selection = self.selection_layer()
            if selection is layer and used:  # shapes drawn while the analysis ran are kept
                selection.selected_data = set(range(min(used, len(selection.data))))
                selection.remove_selected()
            self.viewer.layers.selection.active = selection
            if selection is layer:
                selection.mode = tool

        self.apply(previous, then=then)

    def _places(self, frame: int | None) -> np.ndarray | None:
        """Where the particles are for regions read on ``frame``, (n, 2) x, y in px: the result's tracks
        (as the analysis reads the regions), else the fits on that frame; None with neither."""
        model = self.model
        loc = getattr(model.result, "localizations", None)
        if loc is not None and "particle" in loc and model.result_fits is model.localizations:
            tracks = loc[loc["particle"] >= 0]
            if len(tracks):
                places = region_positions(tracks[["particle", "frame", "x_px", "y_px"]], frame)
                return places[["x_px", "y_px"]].to_numpy(np.float64)
        fits = model.localizations
        if fits is None or not len(fits):
            return None
        if "frame" in fits:  # without a frame, as the tracks' first positions: the first frame's fits
            fits = fits[fits["frame"] == (frame if frame is not None else fits["frame"].min())]
        return fits[["x_px", "y_px"]].to_numpy(np.float64)

    def _one_region(self, regions: list, frame: int | None, what: str) -> list:
        """One region for ``what`` from the regions drawn: the one, or for several the hull of the
        particles inside any of them, refused when that hull would take in particles outside them.

        Raises
        ------
        InputError
            For several regions with no fits to join them by, none inside them, or a hull that
            takes in others.
        """
        if len(regions) == 1:
            return regions[0]
        places = self._places(frame)
        if places is None or not len(places):
            raise InputError(f"{len(regions)} regions drawn for {what}: draw one, or press Fit first to join them")
        x_px, y_px = places.T
        inside = np.zeros(len(places), bool)
        for region in regions:
            inside |= in_region(x_px, y_px, region)
        if not inside.any():
            raise InputError(
                f"no particle lies in the {len(regions)} regions drawn for {what}: draw around its particles"
            )
        hull = points_region(places[inside])
        others = int((in_region(x_px, y_px, hull) & ~inside).sum())
        if others:
            raise InputError(
                f"the {len(regions)} regions drawn for {what} join into one that takes in {others} "
                f"particle{'s' if others > 1 else ''} outside them: draw one region around its particles only"
            )
        return hull

    def _region_parameters(self) -> dict:
        names = ("device_roi", "reference_rois", "roi_frame", "bodies", "substrate")
        return {key: getattr(self.model.parameters, key) for key in names}

    def _typed_name(self) -> str:
        name = self.body_name.value.strip()
        if not name:
            raise InputError("type a name for the body in 'body name' first")
        return spec_of("bodies").check("bodies", [(name, (0, 0, 1, 1))])[0][0]

    # -- the bodies' table ---------------------------------------------------------------------

    def show_bodies(self, result) -> None:
        """Fill the table from ``result.bodies`` (one row a body, its colour in the first cell)."""
        bodies = result.bodies if result.bodies is not None else None
        self.table.blockSignals(True)
        self.table.clearSelection()
        self.table.setRowCount(0 if bodies is None else len(bodies))
        colours = body_colours(result)
        for row, record in enumerate([] if bodies is None else bodies.to_dict("records")):
            for column, (_, key) in enumerate(BODY_TABLE_COLUMNS):
                value = record.get(key) if key else None
                if isinstance(value, float):
                    text = "" if not np.isfinite(value) else (f"{value:.2g}" if key == "p_value" else f"{value:.3g}")
                else:
                    text = "" if value is None else str(value)
                item = QTableWidgetItem(text)
                if key is None:
                    item.setBackground(QColor(colours.get(record["body"], ("", "#8c8c8c"))[1]))
                self.table.setItem(row, column, item)
        self.table.resizeColumnsToContents()
        self.table.blockSignals(False)
        selected = self.model.selected_body
        if bodies is not None and selected in set(bodies["body"]):
            self.table.selectRow(list(bodies["body"]).index(selected))
        elif BODY_LAYER in self.viewer.layers:  # the ring of a body that is gone
            self.viewer.layers.remove(BODY_LAYER)

    def selected_bodies(self) -> list[str]:
        """The names of the bodies selected in the table, in table order."""
        rows = sorted({index.row() for index in self.table.selectedIndexes()})
        return [self.table.item(row, 1).text() for row in rows if self.table.item(row, 1) is not None]

    def _row_selected(self) -> None:
        names = self.selected_bodies()
        result = self.model.result
        self.model.select_body(names[0] if len(names) == 1 else None)
        if result is None:
            return
        loc = result.localizations
        chosen = loc[loc["body"].isin(names) & (loc["particle"] >= 0)] if "body" in loc and names else loc.iloc[:0]
        if BODY_LAYER in self.viewer.layers:
            self.viewer.layers.remove(BODY_LAYER)
        if len(chosen):
            active = self.viewer.layers.selection.active
            self.viewer.add_points(
                chosen[["frame", "y_px", "x_px"]].to_numpy(np.float64),
                name=BODY_LAYER,
                symbol="ring",
                size=9,
                face_color="white",
                border_width=0,
                **image_placement(self.viewer, self.model.image_layer, with_time=True),
            )
            self.viewer.layers.selection.active = active if active in self.viewer.layers else None

    def _hull_of(self, names: list[str]) -> list[tuple[float, float]]:
        """A polygon around the bodies' particles where the regions are read (``roi_frame``)."""
        loc = self.model.result.localizations
        tracks = loc[loc["body"].isin(names) & (loc["particle"] >= 0)]
        places = region_positions(tracks[["particle", "frame", "x_px", "y_px"]], self.model.parameters.roi_frame)
        return points_region(places[["x_px", "y_px"]].to_numpy())

    def _redraw(self, names: list[str], new_name: str, substrate: bool = False) -> None:
        """The bodies ``names`` as one body drawn as ``new_name`` (their hull), and analysed again."""
        params = self.model.parameters
        previous = self._region_parameters()
        region = self._hull_of(names)
        changes: dict = {}
        if params.device_roi is not None and "device" in names:
            changes["device_roi"] = None
        if params.reference_rois and "substrate" in names:
            changes["reference_rois"] = ()
        kept = tuple((n, r) for n, r in params.bodies if n not in names and n != new_name)
        changes["bodies"] = (*kept, (new_name, region))
        if substrate or params.substrate in names:
            changes["substrate"] = new_name
        try:
            self.model.update_parameters(**changes)
        except InputError as error:
            report(self.status, error)
            return

        def then() -> None:
            self.model.select_body(new_name)
            self.show_bodies(self.model.result)

        self.apply(previous, then=then)

    def _chosen(self, at_least: int = 1) -> list[str] | None:
        names = self.selected_bodies()
        if len(names) < at_least or self.model.result is None:
            what = "two or more bodies" if at_least > 1 else "a body"
            report(self.status, f"select {what} in the table first (press Analyze if it is empty)")
            return None
        return names

    def rename(self, *_) -> None:
        """The selected body drawn under the name typed."""
        names = self._chosen()
        if names is None:
            return
        if len(names) > 1:
            report(self.status, "select one body to name (Merge joins several)")
            return
        try:
            name = self._typed_name()
        except InputError as error:
            report(self.status, error)
            return
        self._redraw(names, name)

    def merge(self, *_) -> None:
        """The selected bodies as one, named as the first (or as typed)."""
        names = self._chosen(2)
        if names is None:
            return
        name = self.body_name.value.strip() or names[0]
        self._redraw(names, name)

    def make_substrate(self, *_) -> None:
        """The selected body as the substrate, which the others are measured against."""
        names = self._chosen()
        if names is None:
            return
        if len(names) > 1:
            report(self.status, "select one body for the substrate")
            return
        self._redraw(names, names[0], substrate=True)

    @property
    def busy(self) -> bool:
        """Whether an analysis of the roles is running."""
        return self.job.busy

    def automatic(self, *_) -> None:
        self.model.update_parameters(device_roi=None, reference_rois=(), roi_frame=None, bodies=(), substrate=None)
        self.apply()

    def apply(self, previous: dict | None = None, then=None) -> None:
        """Link and assign roles as the analysis will, in a worker, and show the tracks coloured by
        role; if it is refused, the parameters go back to ``previous`` (when given). ``then()`` runs
        once the result is shown."""

        def refused() -> None:
            if previous is not None:
                self.model.update_parameters(**previous)

        try:
            job = self.model.analysis()
        except InputError as error:
            report(self.status, error)
            refused()
            return
        self.job.start(
            job,
            lambda result: self._applied(result, job.inputs, then),
            desc="finding the bodies",
            failed=refused,
            cancelled=refused,  # Cancel puts the earlier regions back: nothing was changed
            replace=True,
        )

    def _applied(self, result, inputs, then) -> None:
        announce(result.messages, self.model)
        self.model.set_result(result, inputs)
        if self.model.result is not result:  # a newer analysis is shown already
            return
        show_tracks(self.viewer, result, self.model.image_layer)
        self.show_bodies(result)
        bodies = result.bodies if result.bodies is not None else []
        summary = result.summary
        self.status.value = (
            f"{len(bodies)} rigid bod{'y' if len(bodies) == 1 else 'ies'}: {summary['n_device_particles']} device and "
            f"{summary['n_reference_particles']} reference particles; {tracks_legend(result, lines=False)}"
        )
        if then is not None:
            then()
