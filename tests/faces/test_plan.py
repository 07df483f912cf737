"""``napari-mems-kin plan``: the precision a design will reach, checked against the simulator, and from a run."""

import json

import numpy as np
import pytest

from napari_mems_kin import analyze, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.kinematics.uncertainties import uncertainty
from napari_mems_kin.plan import DETECTION_Z, Design, plan_design

STILL = dict(n_transients=0, device_rocking_urad=0.0, rotation_jitter_urad=0.0)


def design_of(truth) -> Design:
    """The design a simulation was made with, its constellation's RMS radius from the truth."""
    p = truth.parameters
    device = truth.particles[(truth.particles["frame"] == 0) & (truth.particles["role"] == "device")]
    xy = device[["x_nm", "y_nm"]].to_numpy()
    return Design(
        n_particles=p.n_particles,
        photons=p.photons,
        photon_ratio=p.photon_ratio,
        constellation_rms_radius_nm=float(np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1)))),
        background_photons=p.background_photons,
        pixel_size_nm=p.pixel_size_nm,
        sigma_nm=p.sigma_nm,
        jitter_nm=p.jitter_nm,
        n_reference=p.n_reference,
        frames_per_position=p.frames_per_position,
    )


@pytest.mark.parametrize(
    "overrides",
    [
        dict(jitter_nm=0.89),  # the small preset: jitter dominates
        dict(n_reference=4, jitter_nm=2.0, photons=80000.0),  # references take the jitter out
        dict(n_particles=4, photons=20000.0, background_photons=50.0, jitter_nm=0.0),  # too few, dim
    ],
)
def test_the_prediction_matches_the_simulated_measurement_within_10_percent(overrides):
    stack, truth = simulate("small", seed=5, n_positions=200, **{**STILL, **overrides})
    result = analyze(
        stack, pixel_size_nm=truth.parameters.pixel_size_nm, camera_gain_adu_per_photon=1.0, camera_offset_adu=0.0
    )
    predicted = plan_design(design_of(truth))
    # 200 rest pairs: the 2-D figures pool both axes, an SD of 3.5 %
    for key in ("displacement_uncertainty_nm", "orientation_sd_urad"):
        assert result.summary[key] == pytest.approx(predicted[key], rel=0.10), key


def test_the_paper_s_figures_and_what_dominates():
    assert uncertainty(0.91, 0.94, 70.7) == pytest.approx((1.85, 100.0), rel=1e-3)  # the paper rounds
    jittery = plan_design(Design(jitter_nm=2.0))
    assert jittery["dominant"]["translation"] == "stage jitter"
    assert jittery["displacement_uncertainty_nm"] == pytest.approx(
        uncertainty(jittery["sigma_x_nm"], jittery["sigma_y_nm"], 0)[0]
    )
    assert jittery["minimum_detectable_step_nm"] == pytest.approx(DETECTION_Z * jittery["step_distance_uncertainty_nm"])
    few = plan_design(Design(n_particles=3, photons=5000.0))
    assert few["dominant"]["translation"] == "too few particles"
    assert plan_design(Design())["dominant"]["translation"] == "shot noise"
    # the positions for a target: omega / SE^2, the steps' persistence included
    persistent = plan_design(Design(step_sd_nm=2.0, step_autocorrelation=0.9), target_step_se_nm=0.1)
    white = plan_design(Design(step_sd_nm=2.0), target_step_se_nm=0.1)
    assert persistent["positions_for_step_se"] > 15 * white["positions_for_step_se"]


def test_plan_from_the_command_line_a_design_and_a_run(tmp_path, capsys):
    assert main(["plan", "--n-particles", "6", "--photons", "20000", "--target-step-se-nm", "0.2"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(plan_design(Design(n_particles=6, photons=20000.0), target_step_se_nm=0.2)))
    stack, truth = simulate("small", seed=1, n_positions=30)
    analyze(stack, pixel_size_nm=truth.parameters.pixel_size_nm).save(tmp_path / "run")
    assert main(["plan", str(tmp_path / "run"), "--target-step-se-nm", "0.5"]) == 0
    run = json.loads(capsys.readouterr().out)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert run["source"] == "measured run" and run["sigma_x_nm"] == summary["sigma_x_nm"]
    assert run["positions_for_step_se"] == np.ceil(summary["n_steps"] * (summary["step_mean_se_nm"] / 0.5) ** 2)
    # bad input: one line, exit 2
    for argv in (
        ["plan", str(tmp_path / "run"), "--photons", "1000"],
        ["plan", "--photons", "abc"],
        ["plan", "--n-particles", "0"],
        ["plan", str(tmp_path / "nothing")],
        ["plan", "--target-step-se-nm", "-1"],
    ):
        assert main(argv) == 2, argv
        error = capsys.readouterr().err.strip()
        assert error.count("\n") == 0 and error, argv
