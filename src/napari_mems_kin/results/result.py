"""Results: the contract's tables, ``summary.json``, and saving them.

:class:`Result` holds what ``analyze`` measured; :meth:`Result.save` writes
``localizations.csv``, ``poses.csv``, ``steps.csv``, ``summary.json``, the figures and, when
asked, ``report.html``.
:func:`build_summary` assembles the summary from the three tables and the parameters, so the
CSVs alone reproduce it. :func:`read_steps_table` reads a result folder's ``steps.csv`` back
(``compare``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..config.parameters import Parameters
from ..config.spec import jsonable
from ..errors import InputError, worded
from ..io.transactions import atomic_write_text, check_output_folder, folder_transaction, output_lock
from ..kinematics.focus import focus_message
from ..kinematics.uncertainties import calibration_uncertainties, summarize

__all__ = [
    "BODY_FILES",
    "FIGURES",
    "OPTIONAL_RESULT_FILES",
    "REFUSED_FILES",
    "RESULT_FILES",
    "Result",
    "body_view",
    "build_summary",
    "read_steps_table",
    "stack_sha256",
]

#: Files that ``Result.save`` writes (figures under ``figures/``).
RESULT_FILES = ("localizations.csv", "poses.csv", "steps.csv", "summary.json")
#: Written by ``Result.save`` when asked (``stage.csv``: in stability mode); ours all the same
#: (replaced, or removed, by a later save).
#: The bodies' tables (``bodies.csv``, ``body_poses.csv``, ``body_steps.csv``, and
#: ``relative_poses.csv`` when asked for).
BODY_FILES = ("bodies.csv", "body_poses.csv", "body_steps.csv", "relative_poses.csv")
OPTIONAL_RESULT_FILES = ("figures", "report.html", "stage.csv", *BODY_FILES)
#: Files whose presence makes ``Result.save`` refuse a folder without ``force``.
REFUSED_FILES = (*RESULT_FILES, "report.html", "stage.csv", *BODY_FILES)
FIGURES = (
    "trajectory.png",
    "orientation.png",
    "step_histogram.png",
    "step_series.png",
    "step_scatter.png",
    "psf_width.png",
)


#: rows a chunk when a table is written as CSV: a worker thread (the GUI's Export) never holds
#: the GIL for long (one pass over a 3000-row localization table held it 0.13 s), output the same
CSV_CHUNK_ROWS = 500


def _csv(table) -> str:
    """``table`` as CSV text (no index), formatted in chunks of :data:`CSV_CHUNK_ROWS` rows."""
    return table.to_csv(index=False, chunksize=CSV_CHUNK_ROWS)


@dataclass
class Result:
    """What ``analyze`` measured: the contract's tables, the summary and the analysis's notes.

    Attributes
    ----------
    localizations, poses, steps : DataFrame
        The tables of ``localizations.csv``, ``poses.csv`` and ``steps.csv``.
    summary : dict
        ``summary.json``.
    messages : list of str
        What the analysis noted on the way (left-out tracks, missing frames, ...), each naming
        its parameters in braces for a face to word (:func:`napari_mems_kin.errors.worded`);
        ``summary["messages"]`` holds them worded by the parameters' names. Add one with
        :meth:`note`.
    parameters : Parameters or None
        The parameters it ran with.
    stage : DataFrame or None
        Stability mode: the stage's motion (``stage.csv``, :data:`~napari_mems_kin.kinematics.stability.STAGE_COLUMNS`);
        None in actuator mode.
    bodies : DataFrame or None
        ``bodies.csv``: one row a rigid body (:data:`~napari_mems_kin.kinematics.bodies.BODY_COLUMNS`);
        None for a result made otherwise than by the analysis.
    body_poses, body_steps : DataFrame or None
        ``body_poses.csv`` and ``body_steps.csv``: each body's poses (relative to the substrate) and
        steps, a ``body`` column first.
    relative_poses : DataFrame or None
        ``relative_poses.csv``: body B's poses in body A's frame for each ``relative`` pair A:B.
    psf_width : DataFrame or None
        Each frame's median fitted PSF width of the device
        (:func:`~napari_mems_kin.kinematics.focus.psf_width_series`), made with the analysis so that
        the plots dock does not group a long run's fits on the GUI's thread; None for a result made
        otherwise.
    """

    localizations: pd.DataFrame
    poses: pd.DataFrame
    steps: pd.DataFrame
    summary: dict
    messages: list = field(default_factory=list)
    parameters: Parameters | None = None
    stage: pd.DataFrame | None = None
    bodies: pd.DataFrame | None = None
    body_poses: pd.DataFrame | None = None
    body_steps: pd.DataFrame | None = None
    relative_poses: pd.DataFrame | None = None
    psf_width: pd.DataFrame | None = None

    def note(self, message: str) -> None:
        """Add a note (its parameters in braces) to :attr:`messages` and to the summary's."""
        self.messages.append(message)
        self.summary.setdefault("messages", []).append(worded(message))

    @property
    def mode(self) -> str:
        """``actuator`` or ``stability``: what the analysis measured."""
        return "stability" if self.stage is not None else "actuator"

    def save(self, folder: str | Path, force: bool = False, figures: bool = True, report: bool = False) -> Path:
        """Write the tables, ``summary.json``, the figures and (``report``) ``report.html`` into
        ``folder``, as one transaction.

        The set is written into a fresh temporary sibling folder and swapped in whole
        (:func:`~napari_mems_kin.io.transactions.folder_transaction`): an interrupted save leaves the earlier
        set, a finished one the new set, never a mix. Other files in ``folder`` are kept.

        Raises
        ------
        InputError
            If ``folder`` already holds results and ``force`` is false, is a file, or another run
            is writing it.
        """
        out = check_output_folder(folder, REFUSED_FILES, force)
        with output_lock(out):
            check_output_folder(out, REFUSED_FILES, force)  # again, under the lock: no race
            with folder_transaction(out, (*RESULT_FILES, *OPTIONAL_RESULT_FILES)) as tmp:
                atomic_write_text(tmp / "localizations.csv", _csv(self.localizations))
                atomic_write_text(tmp / "poses.csv", _csv(self.poses))
                atomic_write_text(tmp / "steps.csv", _csv(self.steps))
                if self.stage is not None:
                    atomic_write_text(tmp / "stage.csv", _csv(self.stage))
                tables = (self.bodies, self.body_poses, self.body_steps, self.relative_poses)
                for name, table in zip(BODY_FILES, tables, strict=True):
                    if table is not None:
                        atomic_write_text(tmp / name, _csv(table))
                atomic_write_text(tmp / "summary.json", json.dumps(jsonable(self.summary), indent=2) + "\n")
                if figures or report:
                    from .figures import figure_pngs, save_figures

                    pngs = figure_pngs(self)
                    if figures:
                        save_figures(self, tmp / "figures", pngs)
                    if report:
                        from .report import report_html

                        atomic_write_text(tmp / "report.html", report_html(self, pngs))
        return out


def body_view(result: Result, body: str | None) -> Result:
    """The result as one body sees it: its poses (relative to the substrate), its steps and its
    summary keys (``summary["bodies"][body]`` over the run's summary, ``summary["body"]`` its name),
    for the plots and the summary of a body that is not the top-level one. ``result`` itself for
    None, for the top-level body, or for a body without poses (the substrate).

    Raises
    ------
    KeyError
        For a name that is no body of the result.
    """
    bodies = result.summary.get("bodies") or {}
    if body is None or result.body_poses is None or result.stage is not None:
        return result
    if body not in bodies:
        raise KeyError(body)
    device = result.localizations.loc[result.localizations["role"] == "device", "body"]
    if (len(device) and body == device.iloc[0]) or body not in set(result.body_poses["body"]):
        return result
    poses = result.body_poses[result.body_poses["body"] == body].drop(columns="body").reset_index(drop=True)
    steps = result.body_steps[result.body_steps["body"] == body].drop(columns="body").reset_index(drop=True)
    for column in ("interval", "frame_a", "frame_b"):
        steps[column] = steps[column].astype(np.int64)
    summary = {**result.summary, **bodies[body], "body": body}
    return dataclasses.replace(result, poses=poses, steps=steps, summary=summary)


def _calibration_block(calibration, terms: dict) -> dict:
    """``summary["calibration"]``: the calibration's record and its standard uncertainty shares
    of the measured numbers (``grid_fit``, ``grid_pitch``, in ``unit``)."""
    block = calibration.summary()
    block["uncertainty_shares"] = {
        name: {"grid_fit": fit, "grid_pitch": pitch, "unit": unit} for name, (fit, pitch, unit) in terms.items()
    }
    return jsonable(block)


def build_summary(
    localizations: pd.DataFrame,
    poses: pd.DataFrame,
    steps: pd.DataFrame,
    params: Parameters,
    phase: int | None,
    correction,
    source: str,
    source_sha256: str,
    messages: list[str],
    mode: str = "actuator",
    stage: pd.DataFrame | None = None,
    mode_reason: str = "",
    calibration=None,
) -> dict:
    """``summary.json``: provenance, every parameter (and the phase used), the measured numbers.

    Parameters
    ----------
    localizations, poses, steps : DataFrame
        The result's tables.
    params : Parameters
        What the analysis ran with (its pixel size set).
    phase : int
        The phase used (found, when ``params.phase`` is ``auto``).
    correction : Correction
        How the references' motion was removed (``registration.Correction``).
    source, source_sha256 : str
        The input's name and SHA-256.
    messages : list of str
    mode : {"actuator", "stability"}
        What was measured (``params.mode`` resolved); stability mode has no phase.
    stage : DataFrame, optional
        Stability mode: the stage's motion, summarized by
        :func:`~napari_mems_kin.kinematics.stability.stability_summary`.
    mode_reason : str
        Why that mode (given, or what ``--mode auto`` saw), beside it as ``mode_reason``.
    calibration : Calibration, optional
        The grid calibration applied: its terms enter the budget
        (:func:`~napari_mems_kin.kinematics.uncertainties.calibration_uncertainties`) and
        ``calibration`` records it, with its shares of the measured numbers.
    """
    parameters = {**params.to_dict(), "phase_used": phase, "reference_correction_used": correction.mode}
    # stability mode has no positions (phase None), so no rests: the stage's jitter takes their place
    phase_used = phase if stage is None else None
    terms = None
    if calibration is not None:
        terms = calibration_uncertainties(calibration, poses, params.frames_per_position, phase_used)
    measured = summarize(localizations, poses, steps, params, phase_used, correction.mode, terms)
    if stage is not None:
        from ..kinematics.stability import stability_summary

        measured.update(stability_summary(stage, params.frame_interval_s))
    if not measured["rest_pair_consistency"].startswith(("consistent", "not evaluated")):
        messages.append(measured["rest_pair_consistency"])  # too high or too low: either is news
    if measured["psf_widens"]:
        messages.append(focus_message(measured))
    return {
        "version": __version__,
        "input": source,
        "input_sha256": source_sha256,
        "mode": mode,
        "mode_reason": mode_reason,
        "parameters": jsonable(parameters),
        "pixel_size_nm": float(params.pixel_size_nm),
        "camera_calibrated": params.calibrated,
        **measured,
        **({} if calibration is None else {"calibration": _calibration_block(calibration, terms)}),
        "reference_correction": correction.mode,
        "reference_rotation_chi2_ratio": correction.rotation_chi2_ratio,
        "weighting": params.weighting,
        "messages": [worded(message) for message in messages],
    }


def stack_sha256(stack: np.ndarray) -> str:
    """SHA-256 of a stack's pixels, read frame by frame (works on memory maps and dask arrays)."""
    digest = hashlib.sha256()
    for index in range(stack.shape[0] if stack.ndim > 2 else 1):
        frame = np.ascontiguousarray(np.asarray(stack[index] if stack.ndim > 2 else stack))
        digest.update(memoryview(frame).cast("B"))  # the same bytes as tobytes(), without the copy
    return digest.hexdigest()


# ---------------------------------------------------------------------------------------------
# Reading a result folder back
# ---------------------------------------------------------------------------------------------

#: The largest step a steps table may hold, nm (1 m): beyond it the table is not one of ours.
MAX_STEP_NM = 1e9


def read_steps_table(folder: Path, fix: str = "give a folder written by 'analyze'") -> pd.DataFrame:
    """The ``steps.csv`` of an ``analyze`` folder, checked: text, the kind and distance_nm
    columns, and every distance a number (empty for a missing pose) within +-1 m.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it, then ``fix`` (what to give instead).
    """
    path = folder / "steps.csv"
    if not path.is_file():
        raise InputError(f"{folder} holds no steps.csv; {fix}")
    data = path.read_bytes()
    try:
        if b"\0" in data:
            raise UnicodeDecodeError("utf-8", data, 0, 1, "NUL byte")
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (binary, or not UTF-8); {fix}") from None
    try:
        table = pd.read_csv(io.StringIO(text), dtype={"kind": str})
    except pd.errors.EmptyDataError:
        raise InputError(f"{path} is empty; {fix}") from None
    except (pd.errors.ParserError, ValueError) as error:
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise InputError(f"{path}: not a steps table ({reason}); {fix}") from None
    if not {"kind", "distance_nm"} <= set(table.columns):
        raise InputError(f"{path} lacks the kind and distance_nm columns; {fix}")
    distance = pd.to_numeric(table["distance_nm"], errors="coerce")
    text = distance.isna() & table["distance_nm"].notna()
    if text.any():
        row = int(np.flatnonzero(text.to_numpy())[0])
        raise InputError(
            f"{path}: distance_nm {table['distance_nm'].iloc[row]!r} in data row {row + 1} is not a number; {fix}"
        )
    values = distance.to_numpy(dtype=np.float64)
    bad = ~np.isnan(values) & ~(np.abs(values) <= MAX_STEP_NM)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{path}: distance_nm {float(values[row])!r} nm in data row {row + 1} is not a step (finite, "
            f"at most {MAX_STEP_NM:g} nm); {fix}"
        )
    return table.assign(distance_nm=values, kind=table["kind"].astype(str))
