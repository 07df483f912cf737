"""Stability mode end to end: beads on a still sample, from images and from other tools' tables,
with the detections real tables have (missed, spurious, blinking), and the linking that keeps
tracks from jumping between nearby points."""

import json

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import Parameters, analyze, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.errors import InputError
from napari_mems_kin.io.tables import read_localization_table, write_thunderstorm_csv
from napari_mems_kin.kinematics.stability import STAGE_COLUMNS
from napari_mems_kin.kinematics.tracks import link_tracks, unlink_outliers
from napari_mems_kin.pipeline import analyze_localizations, analyze_table
from napari_mems_kin.simulation.stability import simulate_stability_table

#: a still bead sample in the image simulator: no steps, drift, a random walk and jitter,
#: unequal particles
STILL = dict(
    step_mean_nm=0.0,
    step_sd_nm=0.0,
    curvature_rad_per_mm=0.0,
    device_rocking_urad=0.0,
    rotation_walk_urad=0.0,
    frames_per_position=1,
    n_positions=60,
    jitter_nm=3.0,
    drift_nm_per_frame=(0.4, -0.2),
    drift_random_walk_nm=0.5,
    photon_ratio=4.0,
    sigma_spread=0.2,
)
#: a bead table as a stability study has it: 20 beads, 240 frames, 10 % missed, 5 % spurious, blinking
FLAWED = dict(
    n_beads=20,
    n_frames=240,
    drift_nm_per_frame=(0.5, -0.3),
    random_walk_nm=0.5,
    jitter_nm=2.0,
    drop_fraction=0.1,
    spurious_fraction=0.05,
    blink=0.1,
)


def _z(stage: pd.DataFrame, truth_x: np.ndarray, truth_y: np.ndarray) -> np.ndarray:
    """(estimate - truth) / SE per frame and axis, the run's mean error taken out (the first frame's
    error, which every frame of ``stage.csv`` shares, and nothing else): each frame's own SE is
    tested, frames being independent."""
    z = []
    for axis, truth in (("x", truth_x), ("y", truth_y)):
        error = stage[f"{axis}_nm"].to_numpy() - truth
        z.append((error - np.nanmean(error)) / stage[f"{axis}_se_nm"].to_numpy())
    z = np.concatenate(z)
    return z[np.isfinite(z)]


def test_a_bead_stack_without_actuator_gives_the_stability_report(tmp_path):
    """Images of a still sample: auto mode finds nothing actuated, registers the stage and reports
    it; the stage is within its propagated uncertainty of the truth; the same fits read back as a
    ThunderSTORM table give the same report."""
    stack, truth = simulate("small", seed=3, **STILL)
    pixel_nm = truth.parameters.pixel_size_nm
    result = analyze(stack, pixel_size_nm=pixel_nm, frames_per_position=2, frame_interval_s=0.5)
    summary = result.summary
    assert summary["mode"] == "stability" and result.mode == "stability"
    assert any(m.startswith("stability mode: nothing moves as a device") for m in result.messages)
    assert list(result.stage.columns) == STAGE_COLUMNS and len(result.stage) == 60
    assert result.stage["x_nm"].notna().all() and summary["n_stage_particles"] == truth.parameters.n_particles
    assert summary["n_steps"] == 0 and summary["n_rests"] == 0 and result.steps.empty
    poses = truth.poses
    z = _z(
        result.stage,
        (poses["observed_x_nm"] - poses["observed_x_nm"].iloc[0]).to_numpy(),
        (poses["observed_y_nm"] - poses["observed_y_nm"].iloc[0]).to_numpy(),
    )
    assert np.abs(z).max() < 4.5 and 0.6 < np.mean(z**2) < 1.6
    assert abs(summary["stage_drift_x_nm_per_frame"] - 0.4) < 4 * summary["stage_drift_x_se_nm_per_frame"] + 0.05
    assert summary["stage_drift_nm_per_min"] == pytest.approx(summary["stage_drift_nm_per_frame"] * 120)
    assert summary["stage_allan_deviation"][0]["tau_s"] == 0.5
    from napari_mems_kin.watch import status_line

    class Live:  # what status_line reads of a LiveAnalysis
        n_frames, waiting = 60, ""

    line = status_line(Live(), result)
    assert line.startswith("60 frames, stability, 6 stage particles: drift") and "jitter" in line
    # the same fits as a ThunderSTORM table: the same stage, to the fit's tolerance
    fits = result.localizations[result.localizations["status"] == "converged"].drop(columns=["particle", "role"])
    path = write_thunderstorm_csv(fits, tmp_path / "beads.csv", pixel_nm)
    from_table = analyze_table(
        read_localization_table(path, pixel_size_nm=pixel_nm), frames_per_position=2, frame_interval_s=0.5
    )
    assert from_table.summary["mode"] == "stability"
    motion = ["frame", "x_nm", "y_nm", "theta_urad", "n_particles"]
    pd.testing.assert_frame_equal(from_table.stage[motion], result.stage[motion], rtol=0, atol=1e-6)
    # the SEs come from the table's one uncertainty column (eq. 1), the image's from each axis's fit
    np.testing.assert_allclose(from_table.stage["x_se_nm"], result.stage["x_se_nm"], rtol=0.02)
    for key in ("stage_drift_x_nm_per_frame", "stage_net_drift_nm", "stage_jitter_nm"):
        assert from_table.summary[key] == pytest.approx(summary[key], abs=1e-6)
    assert from_table.summary["stage_precision_nm"] == pytest.approx(summary["stage_precision_nm"], rel=0.02)


@pytest.mark.parametrize("frames_per_position", [1, 2, 3])
def test_a_flawed_bead_table_keeps_the_stage_on_track(frames_per_position):
    """Missed, spurious and blinking detections: every frames per position from 1 to 3 runs (no
    step or rest labelled), the tracks do not jump between beads, no spurious point moves the
    stage, every frame with at least 3 beads gets a pose, and the stage never leaves the truth
    by more than its uncertainty allows."""
    z = []
    for seed in range(3):
        table, truth = simulate_stability_table(seed=10 * frames_per_position + seed, **FLAWED)
        bead = table.pop("bead").to_numpy()
        params = Parameters(pixel_size_nm=100.0, frames_per_position=frames_per_position)
        if frames_per_position == 1:  # its drift could be an actuator's steady steps: auto asks (issue 23)
            with pytest.raises(InputError, match="cannot be told apart"):
                analyze_localizations(table, params, np.arange(240))
            params = Parameters(pixel_size_nm=100.0, frames_per_position=1, mode="stability")
        result = analyze_localizations(table, params, np.arange(240))
        assert result.summary["mode"] == "stability" and result.steps.empty
        assert not any("device" in m and "stability mode" not in m for m in result.messages), result.messages
        fits = result.localizations.assign(bead=bead)
        linked = fits[fits["particle"] >= 0]
        beads_per_track = linked[linked["bead"] >= 0].groupby("particle")["bead"].nunique()
        assert (beads_per_track == 1).all()  # no track holds two beads
        stage_points = fits[fits["role"] == "stage"]
        assert (stage_points["bead"] >= 0).mean() > 0.998  # at most a stray spurious point
        found = fits[fits["bead"] >= 0].groupby("frame").size().reindex(range(240), fill_value=0)
        posed = result.stage.set_index("frame")["x_nm"].notna()
        assert posed[found >= 3].all()
        z.append(_z(result.stage, truth["x_nm"].to_numpy(), truth["y_nm"].to_numpy()))
    z = np.concatenate(z)
    assert np.abs(z).max() < 5.0  # no jump
    assert 0.75 < np.mean(z**2) < 1.3


def test_linking_drops_a_point_a_track_took_while_its_particle_was_missing():
    """A bead missed in frame 5 while a spurious detection lies 300 nm away: the spurious point
    joins the bead's track (the nearest free point) and is taken out of it again; the bead's
    track goes on unbroken. Blinking off for 3 frames, the same."""
    rng = np.random.default_rng(0)
    frames, x, y = [], [], []
    beads = np.array([[0.0, 0.0], [2000.0, 0.0], [0.0, 2000.0]])
    for frame in range(20):
        for k, (bx, by) in enumerate(beads):
            if (k == 0 and frame == 5) or (k == 1 and frame in (9, 10, 11)):
                continue
            frames.append(frame), x.append(bx + rng.normal(0, 3)), y.append(by + rng.normal(0, 3))
        if frame == 5:
            frames.append(frame), x.append(300.0), y.append(0.0)
        if frame == 10:
            frames.append(frame), x.append(2000.0), y.append(250.0)
    frames, x, y = np.array(frames), np.array(x), np.array(y)
    ids = link_tracks(frames, x, y, 500.0)
    spurious = (np.isclose(x, 300.0) & np.isclose(y, 0.0)) | (np.isclose(x, 2000.0) & np.isclose(y, 250.0))
    assert (ids[spurious] == -1).all()
    for bx, by in beads:
        mine = np.hypot(x - bx, y - by) < 50
        assert len(np.unique(ids[mine])) == 1 and ids[mine][0] >= 0


@pytest.mark.parametrize("frames_per_position, first", [(1, 0), (2, 0), (10, 9), (10, 0)])
def test_linking_keeps_a_stepping_device_whole(frames_per_position, first):
    """A device stepping 50 nm (every frame, every second, every tenth frame) with 1 nm noise keeps
    every point, its first and last included, also when the run starts on a position's last frame
    (the first link a step) or ends on a position's first."""
    rng = np.random.default_rng(1)
    frames = np.repeat(np.arange(first, first + 41), 3)
    position = (frames // frames_per_position) * 50.0
    offsets = np.tile([0.0, 1500.0, 3000.0], 41)
    x = position + offsets + rng.normal(0, 1, len(frames))
    y = np.tile([0.0, 800.0, -600.0], 41) + rng.normal(0, 1, len(frames))
    ids = link_tracks(frames, x, y, 500.0)
    assert (ids >= 0).all() and len(np.unique(ids)) == 3
    np.testing.assert_array_equal(unlink_outliers(ids, frames, x, y), ids)


def test_a_kick_of_the_whole_stage_is_kept():
    """Every bead 200 nm off in one frame (the stage knocked): the body moved, nothing is unlinked."""
    rng = np.random.default_rng(2)
    beads = rng.uniform(0, 20000, (12, 2))
    frames = np.repeat(np.arange(30), 12)
    xy = np.tile(beads, (30, 1)) + rng.normal(0, 2, (360, 2))
    xy[frames == 14] += [200.0, 0.0]
    ids = link_tracks(frames, xy[:, 0], xy[:, 1], 500.0)
    assert (ids >= 0).all() and len(np.unique(ids)) == 12


def test_few_large_steps_are_an_actuator():
    """Ten frames a position and 50 nm steps: few pairs cross a position change, but they are far
    beyond the rests' noise: never called still (with fewer than three such pairs at the count given
    the other counts find the steps, or the test cannot be made and the body is analysed as a
    device)."""
    from napari_mems_kin.kinematics.bodies import step_test

    rng = np.random.default_rng(3)
    for n_frames, count in ((100, 10), (100, 20), (60, 20)):
        frames = np.arange(n_frames)
        poses = pd.DataFrame(
            {
                "frame": frames,
                "x_nm": (frames // count) * 50.0 + rng.normal(0, 1, n_frames),
                "y_nm": rng.normal(0, 1, n_frames),
            }
        )
        test = step_test(poses, count, relative=False, alternatives=True)
        assert not test.p_value >= 0.01, (n_frames, count, test)  # never called still (NaN: untested, a device)


def test_an_actuated_device_without_references_stays_actuator():
    """A device that steps, with no reference to tell it from the stage: auto mode labels its steps."""
    stack, truth = simulate("small", n_positions=40, seed=2, n_reference=0)
    result = analyze(stack, pixel_size_nm=truth.parameters.pixel_size_nm)
    assert result.summary["mode"] == "actuator" and result.stage is None
    assert result.summary["n_steps"] == 39


def test_a_short_run_is_not_called_still():
    """Too few pairs to tell: the actuator's analysis, as before stability mode existed."""
    table, _ = simulate_stability_table(n_beads=8, n_frames=6, jitter_nm=1.0, seed=0)
    result = analyze_localizations(
        table.drop(columns="bead"), Parameters(pixel_size_nm=100.0, frames_per_position=1), np.arange(6)
    )
    assert result.summary["mode"] == "actuator"


@pytest.mark.parametrize("seed", [4, 5])
def test_a_flawed_bead_table_on_a_stage_vibrating_along_one_axis_goes_to_stability_by_itself(tmp_path, capsys, seed):
    """The flawed bead table (20 beads, 240 frames, missed, spurious and blinking beads) on a stage
    that also vibrates along one axis (12.9 nm along, 1.1 nm across, correlated frame to frame, as
    the two published ThunderSTORM tables of issue 23), from a ThunderSTORM file with the default
    options: stability mode, no steps, and the stage within its noise of the truth (the old
    "directed motion" rule called it an actuator with 120 steps of 6.3 nm)."""
    from napari_mems_kin.simulation.motion_cases import StageMotion

    table, truth = simulate_stability_table(seed=seed, **FLAWED)
    vibration = StageMotion(correlated_jitter_nm=(12.9, 1.1), correlation=0.7, axis_rad=0.5)
    shift = vibration.sample(FLAWED["n_frames"], np.random.default_rng(seed))
    frame = table["frame"].to_numpy()
    table["x_nm"] += shift[frame, 0]
    table["y_nm"] += shift[frame, 1]
    table["x_px"], table["y_px"] = table["x_nm"] / 100.0, table["y_nm"] / 100.0
    csv = write_thunderstorm_csv(table.drop(columns="bead"), tmp_path / "beads.csv", 100.0)
    out = tmp_path / "out"
    assert main(["analyze", str(csv), "--out", str(out), "--pixel-size", "100", "--no-figures"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "stability" and summary["n_steps"] == 0
    assert summary["bodies"]["device"]["role"] == "still" and summary["bodies"]["device"]["p_value"] > 0.01
    stage = pd.read_csv(out / "stage.csv")
    expected = truth[["x_nm", "y_nm"]].to_numpy() + shift  # the stage relative to frame 0, vibration included
    error = stage[["x_nm", "y_nm"]].to_numpy() - expected
    error -= np.nanmean(error, axis=0)
    assert np.sqrt(np.nanmean(error**2)) < 1.5


def test_cli_stability_report_from_a_thunderstorm_table(tmp_path, capsys):
    """`analyze beads.csv --frame-interval 0.5`: stage.csv, summary keys, the three stage figures,
    one line of what was measured; --mode stability with a region takes the stage from it."""
    table, _ = simulate_stability_table(seed=4, **FLAWED)
    csv = write_thunderstorm_csv(table.drop(columns="bead"), tmp_path / "beads.csv", 100.0)
    out = tmp_path / "out"
    assert main(["analyze", str(csv), "--out", str(out), "--pixel-size", "100", "--frame-interval", "0.5"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "stability, 240 frames, 20 stage particles: drift" in line and "nm/min" in line and "jitter" in line
    stage = pd.read_csv(out / "stage.csv")
    assert list(stage.columns) == STAGE_COLUMNS and len(stage) == 240
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "stability" and summary["parameters"]["mode"] == "auto"
    assert summary["frame_interval_s"] == 0.5 and summary["input_format"] == "thunderstorm"
    allan = summary["stage_allan_deviation"]
    assert [a["tau_frames"] for a in allan][:4] == [1, 2, 4, 8] and all(
        a["x_low_nm"] < a["x_nm"] < a["x_high_nm"] for a in allan
    )
    assert sorted(p.name for p in (out / "figures").iterdir()) == [
        "psf_width.png",
        "stage_allan.png",
        "stage_drift.png",
        "stage_path.png",
    ]
    region = tmp_path / "region"
    assert (
        main(
            [
                "analyze",
                str(csv),
                "--out",
                str(region),
                "--pixel-size",
                "100",
                "--mode",
                "stability",
                "--reference-roi",
                "0,0,100,200",
            ]
        )
        == 0
    )
    fits = pd.read_csv(region / "localizations.csv")
    first = fits[fits["particle"] >= 0].sort_values("frame").groupby("particle").first()
    stage_tracks = first[first["role"] == "stage"]
    assert len(stage_tracks) >= 3 and (stage_tracks["x_px"] < 100).all() and (stage_tracks["y_px"] < 200).all()
    assert (first.loc[(first["x_px"] >= 100) | (first["y_px"] >= 200), "role"] == "unassigned").all()
    # an actuator's results in that folder are replaced whole: no stage.csv left behind
    stack, truth = simulate("small", n_positions=20, seed=1)
    from napari_mems_kin.io.ome import write_ome_tiff

    tif = write_ome_tiff(tmp_path / "device.ome.tif", stack, stack.shape, stack.dtype, truth.parameters.pixel_size_nm)
    assert main(["analyze", str(tif), "--out", str(out), "--force", "--no-figures"]) == 0
    assert not (out / "stage.csv").exists() and json.loads((out / "summary.json").read_text())["mode"] == "actuator"
