"""The simulator cases whose analysis tables are pinned in ``tests/data/regression``.

A change that is not meant to change results must not change a single one.
``python tests/faces/regression_cases.py`` writes the pinned tables with the code as it is;
``tests/faces/test_regression.py`` checks the code against them to the fit's tolerance. Pinned
first before the reorganisation of issue 10; pinned again by issue 11, whose defaults change the
results on purpose (local threshold, ROIs to the limit, weighted registration, translation-only
reference correction, angles counter-clockwise on screen). The poses then gained their standard
errors (``x_se_nm, y_se_nm, theta_se_urad``): columns added, every other value as pinned. Issue
24 changed the step statistics on purpose (the step size along the path, ``step_nm``, a column
added; the AR(p)-prewhitened HAC): the summaries' ``step_*``, ``rotation_per_step_*`` and
``curvature_*`` keys that moved were pinned again, nothing else. Then the fits' standard errors
were pooled to the run's noise scale (``noise_scale``, a column added): the localizations'
``x_se_*, y_se_*`` pinned again, and, as an uncalibrated camera's registration weights come from
them, the weighted cases' poses, steps and summary.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).parents[1] / "data" / "regression"

#: name -> (simulation preset, simulation overrides, analyze options)
CASES = {
    "small_defaults": ("small", {"seed": 11}, {}),
    "paper_short": ("paper", {"n_positions": 24, "seed": 3, "n_transients": 1}, {}),
    # the paper's literal method: one global threshold, its tight boxes, a plain centroid
    "paper_literal": (
        "paper",
        {"n_positions": 24, "seed": 3, "n_transients": 1},
        {"threshold": "global", "margin_px": 0, "weighting": "none", "reference_correction": "rigid"},
    ),
    "small_references_options": (
        "small",
        {"seed": 2, "n_reference": 4, "drift_nm_per_frame": (3, -2), "n_positions": 30},
        {
            "estimator": "mle",
            "psf": "integrated",
            "margin_px": 3,
            "connectivity": 4,
            "background": "mean",
            "k": 5.0,
            "max_link_distance_nm": 400.0,
            "first_n": 10,
            "transient_fraction": 0.4,
        },
    ),
}
TABLES = ("localizations", "poses", "steps")


def run_case(name: str):
    """``(result, pixel_size_nm)`` of one case, analysed with the code as it is."""
    from napari_mems_kin import analyze, simulate

    preset, overrides, options = CASES[name]
    stack, truth = simulate(preset, **overrides)
    pixel = truth.parameters.pixel_size_nm
    return analyze(stack, pixel_size_nm=pixel, **options)


def scalar_summary(summary: dict) -> dict:
    """The summary's numbers (what a refactoring must keep)."""
    return {k: v for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def write_all() -> None:
    HERE.mkdir(parents=True, exist_ok=True)
    for name in CASES:
        result = run_case(name)
        for table in TABLES:
            getattr(result, table).to_csv(HERE / f"{name}.{table}.csv.gz", index=False)
        (HERE / f"{name}.summary.json").write_text(json.dumps(scalar_summary(result.summary), indent=1) + "\n")
        print(f"{name}: {len(result.localizations)} fits, {len(result.poses)} poses", file=sys.stderr)


if __name__ == "__main__":
    write_all()
