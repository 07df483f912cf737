"""The measurement report: one self-contained HTML file for a lab notebook.

:func:`report_html` renders a :class:`~napari_mems_kin.results.result.Result` as one HTML page: the
provenance (input, its SHA-256, the package version, the date and time), the summary with its
GUM uncertainty budget, the measured-over-theory ratios, the analysis's messages, every
parameter, and the five figures embedded as base64 PNG. No external CSS, scripts or images; every
text is escaped. ``analyze --report`` writes it as ``report.html`` inside the result folder
(:meth:`Result.save`, in the same transaction); :func:`write_report` writes it alone (the GUI).
"""

from __future__ import annotations

import base64
import json
import math
from datetime import UTC, datetime
from html import escape
from pathlib import Path

from .. import __version__
from ..config.parameters import flag_words
from ..errors import worded
from .decisions import decisions

__all__ = ["REPORT_FILE", "report_html", "write_report"]

#: the report's file name in a result folder
REPORT_FILE = "report.html"

#: (key, label, unit, key of its standard uncertainty) of the summary's main numbers
_SUMMARY_ROWS = [
    ("n_frames", "frames", "", None),
    ("n_device_particles", "device particles", "", None),
    ("n_reference_particles", "reference particles", "", None),
    ("n_steps", "steps", "", None),
    ("step_mean_nm", "step mean", "nm", "step_mean_combined_uncertainty_nm"),
    ("step_sd_nm", "step SD", "nm", "step_sd_se_nm"),
    ("curvature_rad_per_mm", "curvature", "rad/mm", "curvature_se_rad_per_mm"),
    ("rotation_per_step_mean_urad", "rotation per step", "µrad", "rotation_per_step_mean_se_urad"),
    ("sigma_x_nm", "σx per frame (rest pairs)", "nm", None),
    ("sigma_y_nm", "σy per frame (rest pairs)", "nm", None),
    ("transient_threshold_nm", "transient threshold (a step below it is a transient)", "nm", None),
    ("displacement_uncertainty_nm", "2-D step error", "nm", None),
    ("displacement_precision_nm", "2-D step error, precision limit (theory)", "nm", None),
    ("psf_sigma_nm", "PSF σ (median of the fits)", "nm", None),
    ("psf_sigma_trend_nm_per_frame", "PSF σ trend (focus drift)", "nm/frame", "psf_sigma_trend_se_nm_per_frame"),
    ("psf_widens", "PSF widens (focus drifts)", "", None),
    ("pixel_size_nm", "pixel size", "nm", None),
    ("camera_calibrated", "camera calibrated (gain and offset)", "", None),
    ("reference_correction", "reference correction", "", None),
    ("weighting", "weighting", "", None),
    ("rest_pair_consistency", "rest pairs", "", None),
    ("step_approximate", "step mean's interval approximate (under 100 steps or 30 effective)", "", None),
    ("statistics_method", "standard errors", "", None),
]

#: the same in stability mode: the stage's drift, jitter and precision
_STAGE_ROWS = [
    ("mode", "mode", "", None),
    ("n_frames", "frames", "", None),
    ("n_stage_particles", "stage particles", "", None),
    ("stage_drift_x_nm_per_frame", "drift x", "nm/frame", "stage_drift_x_se_nm_per_frame"),
    ("stage_drift_y_nm_per_frame", "drift y", "nm/frame", "stage_drift_y_se_nm_per_frame"),
    ("stage_drift_nm_per_frame", "drift", "nm/frame", "stage_drift_se_nm_per_frame"),
    ("stage_drift_nm_per_min", "drift", "nm/min", "stage_drift_se_nm_per_min"),
    ("stage_net_drift_nm", "net drift, first to last pose", "nm", None),
    ("stage_jitter_x_nm", "jitter x (about a smooth drift)", "nm", None),
    ("stage_jitter_y_nm", "jitter y (about a smooth drift)", "nm", None),
    ("stage_precision_nm", "stage precision (propagated)", "nm", None),
    ("frame_interval_s", "frame interval", "s", None),
    ("psf_sigma_nm", "PSF σ (median of the fits)", "nm", None),
    ("psf_sigma_trend_nm_per_frame", "PSF σ trend (focus drift)", "nm/frame", "psf_sigma_trend_se_nm_per_frame"),
    ("psf_widens", "PSF widens (focus drifts)", "", None),
    ("pixel_size_nm", "pixel size", "nm", None),
    ("weighting", "weighting", "", None),
]

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 68em; color: #222; line-height: 1.35; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.combined td { font-weight: bold; background: #fafafa; }
code { font-size: 0.95em; word-break: break-all; }
figure { display: inline-block; margin: 0.5em; } figure img { max-width: 100%; width: 36em; }
figcaption { font-size: 0.85em; color: #555; }
"""


def _text(value) -> str:
    """A value as escaped text: floats with 4 significant digits, NaN and None as ``n/a``."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        if math.isinf(value):
            return "∞" if value > 0 else "−∞"
        return escape(f"{value:.4g}")
    if isinstance(value, (list, tuple, dict)):
        return escape(json.dumps(value, default=str, allow_nan=True))
    return escape(str(value))


def _cell(value) -> str:
    numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
    return f'<td class="num">{_text(value)}</td>' if numeric else f"<td>{_text(value)}</td>"


def _table(header: list[str], rows: list[list], row_class=None) -> str:
    lines = ["<table>", "<tr>" + "".join(f"<th>{escape(h)}</th>" for h in header) + "</tr>"]
    for index, row in enumerate(rows):
        css = row_class(index, row) if row_class else None
        lines.append((f'<tr class="{css}">' if css else "<tr>") + "".join(_cell(v) for v in row) + "</tr>")
    lines.append("</table>")
    return "\n".join(lines)


def _summary_section(summary: dict) -> str:
    rows = []
    for key, label, unit, partner in _STAGE_ROWS if summary.get("mode") == "stability" else _SUMMARY_ROWS:
        if key not in summary:
            continue
        rows.append([label, summary[key], summary.get(partner) if partner else "", unit])
    return _table(["quantity", "value", "standard uncertainty", "unit"], rows)


def _budget_section(budgets: dict) -> str:
    from ..kinematics.budget import budget_table

    if not budgets:
        return "<p>No uncertainty budget in this summary.</p>"
    overview = [
        [
            b.get("measurand"),
            b.get("value"),
            b.get("unit"),
            b.get("combined_standard_uncertainty"),
            b.get("effective_dof"),
            b.get("coverage_factor"),
            b.get("expanded_uncertainty"),
        ]
        for b in budgets.values()
    ]
    table = budget_table(budgets)
    components = [list(row) for row in table.itertuples(index=False)]
    for row in components:  # a combined row whose coverage factor is unknown
        row[1] = str(row[1]).replace("k = nan", "k = n/a")
    return (
        "<p>GUM (JCGM 100:2008): u standard uncertainty, c sensitivity coefficient, contribution |c| u, "
        "ν degrees of freedom; U the expanded uncertainty for a coverage probability of 95 %.</p>\n"
        + _table(["measurand", "value", "unit", "u_c", "ν_eff", "k", "U (95 %)"], overview)
        + "\n"
        + _table(
            [
                "measurand",
                "component",
                "type",
                "u",
                "unit",
                "sensitivity c",
                "contribution (U on the combined row)",
                "ν",
            ],
            components,
            lambda i, row: "combined" if str(row[1]).startswith("combined") else None,
        )
    )


def _figures_section(pngs: dict[str, bytes]) -> str:
    parts = []
    for name, data in pngs.items():
        encoded = base64.b64encode(data).decode("ascii")
        parts.append(
            f'<figure><img alt="{escape(name)}" src="data:image/png;base64,{encoded}">'
            f"<figcaption>{escape(name)}</figcaption></figure>"
        )
    return "\n".join(parts) if parts else "<p>No figures.</p>"


def _stage_sections(summary: dict) -> list[str]:
    """Stability mode: the stage's Allan deviation as a table (no steps, so no step budget)."""
    allan = summary.get("stage_allan_deviation") or []
    rows = [
        [
            a.get("tau_frames"),
            a.get("tau_s"),
            a.get("x_nm"),
            a.get("x_low_nm"),
            a.get("x_high_nm"),
            a.get("y_nm"),
            a.get("y_low_nm"),
            a.get("y_high_nm"),
        ]
        for a in allan
    ]
    return [
        "<h2>Stage Allan deviation</h2>",
        "<p>Overlapping Allan deviation of the stage's x and y with its confidence interval (68.3 %).</p>",
        _table(["τ (frames)", "τ (s)", "x (nm)", "x low", "x high", "y (nm)", "y low", "y high"], rows),
    ]


def _body_sections(summary: dict) -> list[str]:
    """The bodies: one table of them all (bodies.csv), then a section per body with steps: its
    summary and its uncertainty budget (the top-level body's are the Summary and budget above)."""
    bodies = summary.get("bodies") or {}
    if not bodies:
        return []
    columns = ("role", "particles", "travel_nm", "test", "p_value", "minimum_detectable_step_nm", "outliers")
    sections = [
        "<h2>Bodies</h2>",
        "<p>Every rigid body found; each is tested for motion "
        + (
            f"relative to the substrate ({escape(str(summary['substrate']))})"
            if summary.get("substrate")
            else "in the camera frame (no substrate)"
        )
        + " at a false-call rate of 1 %, with the step it would find with 95 % power (the minimum "
        "detectable step). The top-level body's summary and budget are those above; the others follow.</p>",
        _table(
            ["body", "role", "particles", "travel (nm)", "test", "p-value", "min. detectable step (nm)", "outliers"],
            [[name, *(entry.get(c) for c in columns)] for name, entry in bodies.items()],
        ),
    ]
    device = summary.get("device_body")
    for name, entry in bodies.items():
        if "n_steps" not in entry or entry.get("role") == "substrate" or name == device:
            continue
        sections += [
            f"<h3>Body {escape(name)}</h3>",
            _summary_section({**summary, **entry, "mode": "actuator"}),
            _budget_section(entry.get("uncertainty_budget") or {}),
        ]
    return sections


def report_html(result, pngs: dict[str, bytes] | None = None, now: datetime | None = None) -> str:
    """The measurement report of ``result`` as one self-contained HTML page.

    Parameters
    ----------
    result : Result
    pngs : dict of str to bytes, optional
        The figures as PNG by file name, if already drawn (:func:`~napari_mems_kin.results.figures.figure_pngs`);
        drawn here otherwise.
    now : datetime, optional
        The date and time to record (default: now, UTC).
    """
    if pngs is None:
        from .figures import figure_pngs

        pngs = figure_pngs(result)
    summary = result.summary
    when = (now or datetime.now(UTC)).isoformat(timespec="seconds")
    source = str(summary.get("input", ""))
    provenance = [
        ["input", source],
        ["input SHA-256", summary.get("input_sha256")],
        ["analysed with napari-mems-kin", summary.get("version", __version__)],
    ]
    if summary.get("version", __version__) != __version__:
        provenance.append(["report written by napari-mems-kin", __version__])
    provenance.append(["report written", when])
    messages = list(summary.get("messages") or getattr(result, "messages", None) or [])
    decided = [[("⚠ " if line.implausible else "") + worded(line.text, flag_words)] for line in decisions(result)]
    transients = summary.get("transients") or []
    ratios = summary.get("measured_over_theory") or {}
    parameters = summary.get("parameters") or {}
    title = f"napari-mems-kin measurement report: {Path(source).name or 'analysis'}"
    body = [
        f"<h1>{escape(title)}</h1>",
        "<h2>Provenance</h2>",
        _table(["item", "value"], provenance),
        "<h2>What the analysis decided</h2>",
        _table(["decision (⚠: implausible, to check)"], decided),
        "<h2>Summary</h2>",
        _summary_section(summary),
        *(
            [
                "<h2>Transients</h2>",
                _table(
                    ["first step", "steps", "smallest step (nm)"],
                    [[t.get("start_step"), t.get("length_steps"), t.get("min_nm")] for t in transients],
                ),
            ]
            if transients
            else []
        ),
        *(
            _stage_sections(summary)
            if summary.get("mode") == "stability"
            else [
                "<h2>Uncertainty budget</h2>",
                _budget_section(summary.get("uncertainty_budget") or {}),
                "<h2>Measured over theory</h2>",
                "<p>Each measured uncertainty over its theoretical counterpart (1 when registration and the "
                "instrument add nothing to the localizations' shot noise).</p>",
                _table(["quantity", "measured / theory"], [[k, v] for k, v in ratios.items()]),
            ]
        ),
        *_body_sections(summary),
        "<h2>Messages</h2>",
        ("<ul>" + "".join(f"<li>{escape(str(m))}</li>" for m in messages) + "</ul>") if messages else "<p>None.</p>",
        "<h2>Figures</h2>",
        _figures_section(pngs),
        "<h2>Parameters</h2>",
        _table(["parameter", "value"], [[k, v] for k, v in parameters.items()]),
    ]
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{escape(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


def write_report(result, folder: str | Path, force: bool = False) -> Path:
    """Write ``report.html`` into ``folder`` alone (atomically, under the folder's lock).

    Raises
    ------
    InputError
        If ``folder`` already holds ``report.html`` and ``force`` is false, is a file, or another
        run is writing it.
    """
    from ..io.transactions import atomic_write_text, check_output_folder, output_lock

    out = check_output_folder(folder, (REPORT_FILE,), force)
    text = report_html(result)
    with output_lock(out):
        check_output_folder(out, (REPORT_FILE,), force)  # again, under the lock: no race
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / REPORT_FILE, text)
    return out / REPORT_FILE
