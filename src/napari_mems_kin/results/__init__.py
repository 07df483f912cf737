"""A measurement's result: its tables and summary, its figures and its HTML report."""

from .._lazy import lazy_exports

#: Each public name and the module it lives in.
_WHERE = {
    "DRAWERS": "figures",
    "STAGE_DRAWERS": "figures",
    "curvature_line": "figures",
    "draw_allan_deviation": "figures",
    "draw_figures": "figures",
    "draw_orientation": "figures",
    "draw_stage_drift": "figures",
    "draw_stage_path": "figures",
    "draw_step_histogram": "figures",
    "draw_step_scatter": "figures",
    "draw_step_series": "figures",
    "draw_trajectory": "figures",
    "drawers_of": "figures",
    "figure_pngs": "figures",
    "save_figures": "figures",
    "step_size_histogram": "figures",
    "REPORT_FILE": "report",
    "report_html": "report",
    "write_report": "report",
    "FIGURES": "result",
    "OPTIONAL_RESULT_FILES": "result",
    "REFUSED_FILES": "result",
    "RESULT_FILES": "result",
    "Result": "result",
    "build_summary": "result",
    "read_steps_table": "result",
    "stack_sha256": "result",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__ = sorted(_WHERE)
