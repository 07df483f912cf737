"""Rigid bodies and what moves (issue 23): segmentation by the rigidity test, the substrate, the
per-body tests, outliers judged by the body, and the bodies' tables, checked against the truth
of simulated localization tables (unequal particles, SEs 0.5-3 nm)."""

import json

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin.config.parameters import Parameters
from napari_mems_kin.errors import InputError
from napari_mems_kin.kinematics.bodies import BODY_COLUMNS, pair_rigidity
from napari_mems_kin.pipeline import analyze_localizations
from napari_mems_kin.simulation import motion_cases as mc


def _analyze(case, **options):
    params = Parameters.from_mapping(
        {"pixel_size_nm": case.pixel_size_nm, "frames_per_position": case.frames_per_position, **options}
    )
    return analyze_localizations(case.table, params, case.frame_index)


def _bodies_found(result) -> dict:
    """{true body: set of body names its tracks were given} over the linked tracks."""
    linked = result.localizations[result.localizations["particle"] >= 0]
    majority = linked.groupby("particle").agg(
        truth=("true_body", lambda s: s.mode()[0]), body=("body", lambda s: s.mode()[0])
    )
    return majority.groupby("truth")["body"].agg(lambda s: set(s)).to_dict()


def test_a_rigid_pair_scores_as_a_standard_normal():
    """The rigidity z of pairs of one rigid body (a stage that drifts, turns and vibrates along one
    axis; SEs from 0.5 to 3 nm) is about N(0, 1): the test is at its stated level."""
    rng = np.random.default_rng(0)
    scores = []
    for _ in range(30):
        n_frames, n_tracks = 200, 8
        places = rng.uniform(0, 10000, (n_tracks, 2))
        theta = np.linspace(0, 0.5, n_frames)
        rotation = np.stack(
            [np.stack([np.cos(theta), -np.sin(theta)], -1), np.stack([np.sin(theta), np.cos(theta)], -1)], -2
        )
        vibration = np.cumsum(rng.normal(0, 5, n_frames))[:, None] * np.array([0.9, 0.1])
        positions = np.einsum("tij,pj->tpi", rotation, places) + vibration[:, None, :]
        se = rng.uniform(0.5, 3.0, n_tracks)
        positions += rng.normal(0, 1, positions.shape) * se[None, :, None]
        z, ratio, _ = pair_rigidity(positions, np.broadcast_to(se**2, (n_frames, n_tracks)))
        scores.append(z[np.triu_indices(n_tracks, 1)])
        assert np.nanmedian(ratio) == pytest.approx(1.0, abs=0.25)
    scores = np.concatenate(scores)
    assert abs(scores.mean()) < 0.15 and 0.8 < scores.std() < 1.25
    assert (scores > 5).mean() < 0.002


def test_small_travel_is_two_bodies_and_the_device_steps():
    """3 nm steps for 40 positions (117 nm in all), 6 device and 6 reference particles: the device
    and the substrate are found apart (the old 50 nm rule made one body and a still stage)."""
    result = _analyze(mc.small_travel_case(seed=1))
    assert result.mode == "actuator"
    assert _bodies_found(result) == {"device": {"device"}, "substrate": {"substrate"}}
    bodies = result.bodies.set_index("body")
    assert list(result.bodies.columns) == BODY_COLUMNS
    assert bodies.loc["device", "role"] == "moving" and bodies.loc["substrate", "role"] == "substrate"
    assert bodies.loc["device", "p_value"] < 1e-3
    steps = result.steps[result.steps["kind"] == "step"]["distance_nm"]
    assert len(steps) == 39 and 2.7 < steps.median() < 3.8


def test_a_still_stage_vibrating_along_one_axis_goes_to_stability_mode():
    """The flawed bead table of issue 16 (20 beads, 240 frames, 10 % missed, 5 % spurious) on a stage
    that vibrates along one axis (12.9 nm along, 1.1 nm across, correlated frame to frame) and
    drifts: one rigid body, no steps, stability mode by itself, with the test and its sensitivity.
    With one frame a position the drift cannot be told from an actuator's steady steps: the mode is
    asked for; without the drift, stability mode again."""
    drifting = mc.StageMotion(
        correlated_jitter_nm=(12.9, 1.1), correlation=0.7, axis_rad=0.6, drift_nm_per_frame=(0.5, -0.3)
    )
    vibrating = mc.StageMotion(correlated_jitter_nm=(12.9, 1.1), correlation=0.7, axis_rad=0.6)
    for frames_per_position, stage in ((2, drifting), (1, vibrating), (1, drifting)):
        case = mc.still_stage_case(
            n_particles=20,
            n_frames=240,
            frames_per_position=frames_per_position,
            stage=stage,
            drop_fraction=0.1,
            spurious_fraction=0.05,
            seed=4,
        )
        if frames_per_position == 1 and stage is drifting:
            with pytest.raises(InputError, match="cannot be told apart"):
                _analyze(case)
            continue
        result = _analyze(case)
        assert result.mode == "stability", frames_per_position
        assert result.summary["bodies"]["device"]["role"] == "still"
        assert np.isfinite(result.summary["bodies"]["device"]["minimum_detectable_step_nm"])
        assert any("would be found with 95 % power" in m for m in result.messages)


@pytest.mark.parametrize("turn_rad", [0.34, 2 * np.pi])
def test_a_turning_device_is_one_body(turn_rad):
    """A device that turns 0.34 rad, or a full turn, keeps all its particles and moves."""
    result = _analyze(mc.rotating_device_case(total_rotation_rad=turn_rad, seed=2))
    assert _bodies_found(result) == {"device": {"device"}, "substrate": {"substrate"}}
    assert result.summary["bodies"]["device"]["role"] == "moving"
    theta = result.poses["theta_urad"].to_numpy()
    assert abs(np.nanmax(theta) - np.nanmin(theta)) == pytest.approx(turn_rad * 1e6, rel=0.05)


def test_two_devices_each_get_their_poses_and_steps(tmp_path):
    """Two actuators in one field: each is a body with its own poses and steps, in the long tables
    and in summary.json; the top-level tables are the one that travels further."""
    case = mc.two_devices_case(step_nm=(3.0, 2.0), seed=3)
    result = _analyze(case)
    found = _bodies_found(result)
    assert found["substrate"] == {"substrate"}
    assert {next(iter(found["device"])), next(iter(found["device2"]))} == {"device", "body2"}
    assert len(found["device"]) == len(found["device2"]) == 1
    assert set(result.body_poses["body"]) == {"device", "body2"}
    assert set(result.body_steps["body"]) == {"device", "body2"}
    # along the path (the distance's noise bias is issue 24's); 39 steps of 1.3 nm noise: SE 0.2 nm
    medians = result.body_steps[result.body_steps["kind"] == "step"].groupby("body")["along_nm"].mean()
    assert medians["device"] == pytest.approx(3.0, abs=0.7) and medians["body2"] == pytest.approx(2.0, abs=0.7)
    out = result.save(tmp_path / "out", figures=False)
    assert pd.read_csv(out / "bodies.csv")["body"].tolist() == ["substrate", "device", "body2"]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["bodies"]) == {"substrate", "device", "body2"} and summary["substrate"] == "substrate"
    assert summary["bodies"]["body2"]["n_steps"] > 30


def test_a_device_jumping_out_and_back_keeps_its_points():
    """250 nm out and back within a frame every 10th frame (6 device particles, 10 references): the
    whole body jumps, which is motion; no excursion point leaves its track."""
    case = mc.excursion_case(step_nm=3.0, seed=5)
    result = _analyze(case)
    assert _bodies_found(result) == {"device": {"device"}, "substrate": {"substrate"}}
    loc = result.localizations
    excursion = loc["frame"].isin(case.truth["excursion_frames"]) & (loc["true_body"] == "device")
    assert excursion.sum() > 0 and (loc.loc[excursion, "particle"] >= 0).all()
    assert result.summary["bodies"]["device"]["outliers"] == 0


def test_one_frame_a_position_without_substrate_asks_for_the_mode():
    """A lone body moving steadily with one frame a position: drift or actuator cannot be told
    apart; auto refuses and names --mode; given the mode, it runs."""
    case = mc.actuator_case(step_nm=3.0, n_reference=0, frames_per_position=1, n_positions=80, seed=6)
    with pytest.raises(InputError, match="cannot be told apart") as error:
        _analyze(case)
    assert "mode" in error.value.parameters
    result = _analyze(case, mode="actuator")
    assert result.mode == "actuator" and (result.steps["kind"] == "step").sum() == 79


def test_the_report_has_a_section_per_body():
    from napari_mems_kin.results.report import report_html

    result = _analyze(mc.two_devices_case(seed=3))
    html = report_html(result, pngs={})
    assert "<h2>Bodies</h2>" in html and "<h3>Body body2</h3>" in html  # the device's are the report's own
    assert html.count("Uncertainty budget") >= 1 and html.count("<h3>Body") == 1


def test_the_data_check_the_fits_standard_errors():
    """SEs given 2x too small (a tool's optimistic precision): the data put a factor of about 4 on
    the variances and the still body stays one body; SEs 2x too large are believed down to half."""
    from napari_mems_kin.kinematics.bodies import MIN_SCALE, segment_bodies

    rng = np.random.default_rng(0)
    n_frames, n_tracks = 200, 8
    places = rng.uniform(0, 10000, (n_tracks, 2))
    se = rng.uniform(0.5, 3, n_tracks)
    stage = np.cumsum(rng.normal(0, 3, (n_frames, 1, 2)), axis=0)
    positions = places[None] + rng.normal(0, 1, (n_frames, n_tracks, 2)) * se[None, :, None] + stage
    everyone = np.ones(n_tracks, bool)
    for factor, expected in ((1.0, 1.0), (0.5, 4.0), (2.0, MIN_SCALE)):
        variance = np.broadcast_to((factor * se) ** 2, (n_frames, n_tracks))
        segmentation = segment_bodies(positions, variance, everyone, everyone)
        assert segmentation.scale == pytest.approx(expected, rel=0.15) and (segmentation.labels == 0).all()


def test_bodies_drawn_twice_or_a_device_substrate_are_refused():
    case = mc.two_devices_case(seed=3)
    with pytest.raises(InputError, match="drawn already"):
        _analyze(case, device_roi=(0, 0, 10, 10), bodies={"device": (0, 0, 20, 20)})
    with pytest.raises(InputError, match="the device is the body measured"):
        _analyze(case, device_roi=(0, 0, 10, 10), substrate="device")


def test_an_image_stack_of_small_travel_finds_the_device_and_its_references():
    """The simulator's images (the small preset: 6 device particles, here with 6 references and
    3 nm steps for 40 positions, 117 nm in all): the device and the references are two bodies
    (the 50 nm rule made them one and reported a still stage), and the steps are the device's."""
    from napari_mems_kin import analyze, simulate

    stack, truth = simulate("small", step_mean_nm=3.0, step_sd_nm=0.0, n_reference=6, seed=5)
    result = analyze(
        stack, pixel_size_nm=truth.parameters.pixel_size_nm, camera_gain_adu_per_photon=1.0, camera_offset_adu=0.0
    )
    assert result.mode == "actuator"
    assert result.summary["n_device_particles"] == 6 and result.summary["n_reference_particles"] == 6
    bodies = result.bodies.set_index("body")
    assert bodies.loc["device", "role"] == "moving" and bodies.loc["substrate", "role"] == "substrate"
    along = result.steps.loc[result.steps["kind"] == "step", "along_nm"]
    assert len(along) == 39 and along.mean() == pytest.approx(3.0, abs=0.5)
