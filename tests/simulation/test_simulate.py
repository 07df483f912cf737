"""The simulator against its own physics and bookkeeping."""

import hashlib
import importlib
import math

import numpy as np
import pytest

from napari_mems_kin import InputError, simulate
from napari_mems_kin.kinematics.registration import rotation_matrix
from napari_mems_kin.kinematics.uncertainties import pooled_sd
from napari_mems_kin.localization.precision import localization_precision
from napari_mems_kin.simulation.parameters import PRESETS, simulation_parameters
from napari_mems_kin.simulation.scene import background_photons
from napari_mems_kin.simulation.simulator import simulate_truth, write_simulation

#: no random motion: no stage jitter or rotation, no device rocking
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0)


def _windows(stack, truth, half_px):
    """Per (frame, particle): the pixels around the particle and their pixel coordinates."""
    for row in truth.particles.itertuples():
        cx, cy = int(round(row.x_px)), int(round(row.y_px))
        window = stack[row.frame, cy - half_px : cy + half_px + 1, cx - half_px : cx + half_px + 1]
        ys, xs = np.mgrid[cy - half_px : cy + half_px + 1, cx - half_px : cx + half_px + 1]
        yield row, window.astype(np.float64), xs, ys


def test_photons_per_particle_within_poisson_error():
    stack, truth = simulate("small", n_positions=10, background_photons=0.0, **QUIET)
    p = truth.parameters
    per_frame = stack.reshape(p.n_frames, -1).sum(axis=1, dtype=np.float64) / p.n_particles
    mean = per_frame.mean()
    standard_error = math.sqrt(p.photons / (p.n_particles * p.n_frames))
    assert abs(mean - p.photons) < 4 * standard_error
    # and each particle alone, inside +-7 sigma
    half = int(math.ceil(7 * p.sigma_nm / p.pixel_size_nm))
    sums = np.array([w.sum() for _, w, _, _ in _windows(stack, truth, half)])
    assert np.all(np.abs(sums - p.photons) < 5 * math.sqrt(p.photons))


def test_psf_width_from_image_moments_within_2_percent():
    stack, truth = simulate("small", n_positions=3, background_photons=0.0, **QUIET)
    p = truth.parameters
    sigma_px = p.sigma_nm / p.pixel_size_nm
    half = int(math.ceil(7 * sigma_px))
    for row, w, xs, ys in _windows(stack, truth, half):
        total = w.sum()
        mx, my = (w * xs).sum() / total, (w * ys).sum() / total
        var_x = (w * (xs - mx) ** 2).sum() / total
        var_y = (w * (ys - my) ** 2).sum() / total
        # Integrating over a pixel adds a^2/12 to the variance of pixel-centre moments.
        for variance in (var_x, var_y):
            assert math.sqrt(variance - 1 / 12) == pytest.approx(sigma_px, rel=0.02)
        assert mx == pytest.approx(row.x_px, abs=0.02)
        assert my == pytest.approx(row.y_px, abs=0.02)


def test_steps_are_differences_of_poses():
    truth = simulate_truth(
        simulation_parameters("small", n_transients=2, drift_nm_per_frame=(0.3, -0.1), device_rocking_urad=0.0)
    )
    poses, steps = truth.poses, truth.steps
    assert len(steps) == len(poses) - 1
    np.testing.assert_allclose(steps["dx_nm"], np.diff(poses["x_nm"]), atol=1e-9)
    np.testing.assert_allclose(steps["dy_nm"], np.diff(poses["y_nm"]), atol=1e-9)
    np.testing.assert_allclose(steps["dtheta_urad"], np.diff(poses["theta_urad"]), atol=1e-9)
    np.testing.assert_allclose(steps["distance_nm"], np.hypot(steps["dx_nm"], steps["dy_nm"]))
    # two frames per position: odd intervals are steps, even ones rests with no motion
    assert list(steps["kind"][:4]) == ["rest", "step", "rest", "step"]
    rests = steps[steps["kind"] == "rest"]
    assert np.all(rests["distance_nm"] == 0) and np.all(rests["dtheta_urad"] == 0)
    assert (poses["theta_urad"].iloc[0], poses["frame"].iloc[-1]) == (0.0, truth.parameters.n_frames - 1)


def test_particles_are_the_rigid_body_moved_by_pose_plus_camera_offset():
    truth = simulate_truth(
        simulation_parameters("small", n_reference=3, drift_random_walk_nm=0.5, rotation_jitter_urad=500.0)
    )
    p, poses = truth.parameters, truth.poses
    centre = poses[["x_nm", "y_nm"]].to_numpy()
    shift = poses[["camera_dx_nm", "camera_dy_nm"]].to_numpy()
    theta = poses["theta_urad"].to_numpy() * 1e-6
    phi = poses["camera_dtheta_urad"].to_numpy() * 1e-6
    # counter-clockwise on screen is clockwise in the image's (x, y down): rotation_matrix(-angle)
    turned = np.einsum("tij,nj->tni", rotation_matrix(-(theta + phi)), truth.body_nm)
    expected_device = centre[:, None] + turned + shift[:, None]
    expected_reference = (
        centre[:, None]
        + np.einsum("tij,tnj->tni", rotation_matrix(-phi), truth.reference_nm[None] - centre[:, None])
        + shift[:, None]
    )
    expected = np.concatenate([expected_device, expected_reference], axis=1)
    n_all = p.n_particles + p.n_reference
    got = truth.particles[["x_nm", "y_nm"]].to_numpy().reshape(p.n_frames, n_all, 2)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    np.testing.assert_allclose(truth.particles["x_px"] * p.pixel_size_nm, truth.particles["x_nm"])
    # the device centroid is the pose: the body is centred on its centroid
    np.testing.assert_allclose(got[:, : p.n_particles].mean(axis=1), centre + shift, atol=1e-6)
    np.testing.assert_allclose(poses["observed_x_nm"], centre[:, 0] + shift[:, 0])
    # references stay put in the sample frame: with the camera motion removed they do not move
    assert np.ptp(truth.reference_nm, axis=0).min() > 0
    assert set(truth.particles["role"]) == {"device", "reference"}


def test_same_seed_same_stack_and_other_seed_other_stack():
    a, truth_a = simulate("small", n_positions=3, seed=7)
    b, truth_b = simulate("small", n_positions=3, seed=7)
    c, _ = simulate("small", n_positions=3, seed=8)
    np.testing.assert_array_equal(a, b)
    assert truth_a.particles.equals(truth_b.particles)
    assert not np.array_equal(a, c)


def test_curvature_heading_and_step_distribution():
    truth = simulate_truth(
        simulation_parameters("paper", n_positions=3000, n_transients=0, heading_rad=0.5, device_rocking_urad=0.0)
    )
    steps = truth.steps[truth.steps["kind"] == "step"]
    # rotation per path length: urad per nm equals rad per mm
    np.testing.assert_allclose(steps["dtheta_urad"] / steps["distance_nm"], -1.91, rtol=1e-9)
    se = 10.6 / math.sqrt(len(steps))
    assert abs(steps["distance_nm"].mean() - 47.3) < 4 * se
    assert steps["distance_nm"].std() == pytest.approx(10.6, rel=0.06)
    first = steps.iloc[0]
    # counter-clockwise on screen, where y points down
    assert math.atan2(-first["dy_nm"], first["dx_nm"]) == pytest.approx(0.5, abs=1e-3)


def test_transients_are_planted_aperiodically():
    truth = simulate_truth(simulation_parameters("paper", n_positions=300, n_transients=3, step_sd_nm=0.0))
    transients = truth.transients
    assert len(transients) == 3
    steps = truth.steps[truth.steps["kind"] == "step"].reset_index(drop=True)
    for row in transients.itertuples():
        segment = steps["distance_nm"].iloc[row.start_interval_step : row.start_interval_step + row.length_steps]
        assert segment.iloc[0] == pytest.approx(47.3 * row.depth_fraction)
        assert np.all(np.diff(segment) > 0)  # recovers step by step
    outside = steps["transient_fraction"] == 1.0
    np.testing.assert_allclose(steps.loc[outside, "distance_nm"], 47.3)
    assert len(set(np.diff(transients["start_interval_step"]))) > 1 or len(transients) < 3


def test_drift_is_linear_plus_random_walk():
    truth = simulate_truth(simulation_parameters("small", drift_nm_per_frame=(0.5, -0.25), **QUIET))
    frames = truth.poses["frame"].to_numpy()
    np.testing.assert_allclose(truth.poses["camera_dx_nm"], 0.5 * frames)
    np.testing.assert_allclose(truth.poses["camera_dy_nm"], -0.25 * frames)
    walk = simulate_truth(simulation_parameters("small", drift_random_walk_nm=1.0, **QUIET))
    increments = np.diff(walk.poses["camera_dx_nm"])
    assert increments.std() == pytest.approx(1.0, rel=0.3)


def test_paper_preset_size_and_uncertainty_near_the_paper():
    truth = simulate_truth(simulation_parameters("paper"))
    p = truth.parameters
    height, width = truth.field_shape_px
    assert 0.6e9 < p.n_frames * height * width * 2 < 0.8e9
    # the whole path and constellation fit inside the field with the margin
    assert truth.particles["x_px"].min() > 3 and truth.particles["x_px"].max() < width - 4
    assert truth.particles["y_px"].min() > 3 and truth.particles["y_px"].max() < height - 4
    positions = truth.poses["position"].to_numpy()
    centroid = localization_precision(p.sigma_nm, p.pixel_size_nm, p.photons, p.background_photons, p.n_particles)
    for axis in ("observed_x_nm", "observed_y_nm"):
        pooled = math.hypot(pooled_sd(truth.poses[axis].to_numpy(), positions), centroid)
        assert pooled == pytest.approx(0.9, rel=0.1)


def test_bleaching_rgb_and_saturation():
    stack, truth = simulate(
        "small", n_positions=4, rgb=True, bleach_particles=[0], bleach_start_frame=2, bleach_time_constant_frames=1.0
    )
    assert stack.shape[-1] == 3 and stack.dtype == np.uint16
    red, green, blue = (stack[..., k].astype(float) for k in range(3))
    assert green.max() > 10 * red.max() and red.max() < 60 and blue.max() < 60
    photons = truth.particles.query("particle == 0")["photons"].to_numpy()
    np.testing.assert_allclose(photons[:3], [257000, 257000, 257000])
    np.testing.assert_allclose(photons[3:], 257000 * np.exp(-np.arange(1, 6)))
    saturated, _ = simulate("small", n_positions=1, bit_depth=12, photons=2e6)
    assert saturated.max() == 4095
    small, _ = simulate("small", n_positions=1, bit_depth=8, photons=2000)
    assert small.dtype == np.uint8


def test_camera_gain_offset_and_read_noise():
    stack, truth = simulate("small", n_positions=1, gain_adu_per_photon=2.0, offset_adu=100, read_noise_e=3.0, **QUIET)
    background = np.median(stack[0])
    assert background == pytest.approx(100 + 2 * 15, abs=2)
    corner = stack[0, :20, :20].astype(float)
    assert corner.std() == pytest.approx(2 * math.sqrt(15 + 9), rel=0.15)


@pytest.mark.parametrize(
    "overrides, words",
    [
        (dict(photons=-5.0), "photons"),
        (dict(n_particles=0), "n_particles"),
        (dict(field_shape_px=(60, 60)), "do not fit"),
        (dict(min_separation_nm=20000.0), "cannot place"),
        (dict(sigma_nm=0.0), "sigma"),
        (dict(no_such_thing=1), "unknown simulation parameter"),
        (dict(photon_ratio=0.5), "photon_ratio"),
        (dict(sigma_spread=1.0), "sigma_spread"),
        (dict(illumination_gradient=1.5), "illumination_gradient"),
        (dict(background_gradient=-2.0), "background_gradient"),
        (dict(reference_layout="ring"), "reference_layout"),
        (dict(device_rocking_urad=-1.0), "device_rocking_urad = -1.0: expected a number, 0 <= value <= 1e\\+06 urad"),
        # issue 13: every field is checked finite, in range and of its type, with its name and unit
        (dict(photons=math.inf), "photons = inf: expected a number"),
        (dict(sigma_nm=math.inf), "sigma_nm = inf: expected a number, 1 <= value <= 100000 nm"),
        (dict(pixel_size_nm=math.inf), "pixel_size_nm = inf: .* nm"),
        (dict(pixel_size_nm=1e-300), "pixel_size_nm = 1e-300"),
        (dict(jitter_nm=math.nan), "jitter_nm = nan"),
        (dict(seed=-1), "seed = -1: expected a whole number, 0 <= value <= 4294967295"),
        (dict(photons="abc"), "photons = 'abc': expected a number"),
        (dict(photons=None), "photons = null: expected a number"),
        (dict(n_particles="6"), "n_particles = '6': expected a whole number"),
        (dict(n_particles=True), "n_particles = True: expected a whole number"),
        (dict(n_particles=2.5), "n_particles = 2.5"),
        (dict(drift_nm_per_frame=5), "drift_nm_per_frame = 5: expected a pair"),
        (dict(drift_nm_per_frame=(1.0, math.inf)), "drift_nm_per_frame = inf"),
        (dict(field_shape_px="abc"), "field_shape_px = 'abc'"),
        (dict(bleach_particles=5), "bleach_particles = 5: expected a list of whole numbers"),
        (dict(rgb=5), "rgb = 5: expected true or false"),
        (dict(photns=5), "unknown simulation parameter 'photns'; did you mean 'photons'"),
        (dict(n_reference=3, reference_layout="cluster", reference_distance_nm=4000.0), "overlap"),
        (dict(n_reference=3, reference_layout="cluster", field_shape_px=(230, 270)), "do not fit"),
    ],
)
def test_nonsense_parameters_are_clear_errors(overrides, words):
    with pytest.raises(InputError, match=words):
        simulate("small", n_positions=2, **overrides)


def test_unknown_preset():
    with pytest.raises(InputError, match="unknown preset"):
        simulate("huge")


# ---------------------------------------------------------------------------------------------
# Unequal particles, gradients, reference clusters, device rocking
# ---------------------------------------------------------------------------------------------


def _per_particle(truth, column):
    """(T, n_all) array of a column of the truth's particles table."""
    p = truth.parameters
    return truth.particles[column].to_numpy().reshape(p.n_frames, p.n_particles + p.n_reference)


def test_photon_ratio_spans_the_particles_log_spaced_in_a_random_order():
    truth = simulate_truth(simulation_parameters("small", n_positions=3, n_reference=3, photon_ratio=4.0))
    p = truth.parameters
    photons = _per_particle(truth, "photons")
    assert np.all(photons == photons[0])  # each particle keeps its brightness
    factor = photons[0] / p.photons
    np.testing.assert_allclose(np.sort(factor), 4.0 ** np.linspace(-0.5, 0.5, 9), rtol=1e-12)
    assert factor.max() / factor.min() == pytest.approx(4.0, rel=1e-12)
    assert not np.all(np.diff(factor) > 0) and not np.all(np.diff(factor) < 0)  # shuffled
    # a lone particle keeps the photons
    lone = simulate_truth(simulation_parameters("small", n_positions=1, n_particles=1, photon_ratio=4.0))
    np.testing.assert_allclose(lone.particles["photons"], p.photons)


def test_sigma_spread_is_a_column_and_the_renderer_draws_each_particle_with_its_own_sigma():
    # particles 3 um apart, so that a bright neighbour's tail stays out of a window
    stack, truth = simulate(
        "small",
        n_positions=2,
        sigma_spread=0.25,
        photon_ratio=3.0,
        background_photons=0.0,
        min_separation_nm=3000.0,
        constellation_diameter_nm=12000.0,
        **QUIET,
    )
    p = truth.parameters
    assert list(truth.particles.columns)[-1] == "sigma_nm"
    sigma = _per_particle(truth, "sigma_nm")
    assert np.all(sigma == sigma[0])
    assert np.all(np.abs(sigma / p.sigma_nm - 1) <= 0.25) and np.ptp(sigma[0]) > 0.1 * p.sigma_nm
    half = int(math.ceil(6 * 1.25 * p.sigma_nm / p.pixel_size_nm))
    for row, w, xs, _ in _windows(stack, truth, half):
        total = w.sum()
        assert total == pytest.approx(row.photons, abs=5 * math.sqrt(row.photons))
        mx = (w * xs).sum() / total
        var_x = (w * (xs - mx) ** 2).sum() / total
        assert math.sqrt(var_x - 1 / 12) == pytest.approx(row.sigma_nm / p.pixel_size_nm, rel=0.02)


def test_defaults_give_equal_particles():
    truth = simulate_truth(simulation_parameters("small", n_positions=2, n_reference=2))
    assert np.all(truth.particles["photons"] == 257000.0)
    assert np.all(truth.particles["sigma_nm"] == 160.0)


def test_illumination_gradient_on_the_photons_and_in_the_rendered_stack():
    g = 0.3
    stack, truth = simulate(
        "small", n_positions=3, n_reference=4, illumination_gradient=g, background_photons=0.0, **QUIET
    )
    p = truth.parameters
    width = truth.field_shape_px[1]
    x = truth.particles["x_px"].to_numpy()
    np.testing.assert_allclose(truth.particles["photons"], p.photons * (1 + g * (2 * x / width - 1)), rtol=1e-12)
    half = int(math.ceil(7 * p.sigma_nm / p.pixel_size_nm))
    sums = np.array([w.sum() for _, w, _, _ in _windows(stack, truth, half)])
    slope, intercept = np.polyfit(x, sums, 1)
    assert slope == pytest.approx(2 * g * p.photons / width, rel=0.02)
    assert intercept == pytest.approx(p.photons * (1 - g), rel=0.005)


def test_background_gradient_in_the_rendered_stack():
    g = 0.5
    stack, truth = simulate("small", n_positions=5, background_gradient=g, photons=1.0, **QUIET)
    p = truth.parameters
    height = truth.field_shape_px[0]
    y = np.arange(height)
    np.testing.assert_allclose(background_photons(p, height), p.background_photons * (1 + g * (2 * y / height - 1)))
    rows = stack.astype(np.float64).mean(axis=(0, 2))
    slope, intercept = np.polyfit(y, rows, 1)
    assert slope == pytest.approx(2 * g * p.background_photons / height, rel=0.02)
    assert intercept == pytest.approx(p.background_photons * (1 - g), rel=0.02)
    # along x the background is flat
    columns = stack.astype(np.float64).mean(axis=(0, 1))
    assert abs(np.polyfit(np.arange(columns.size), columns, 1)[0]) < 0.02 * slope


@pytest.mark.parametrize("heading", [0.0, 0.5])
def test_reference_cluster_geometry_and_distance(heading):
    truth = simulate_truth(
        simulation_parameters("small", n_reference=3, reference_layout="cluster", heading_rad=heading, **QUIET)
    )
    p = truth.parameters
    start = truth.poses[["x_nm", "y_nm"]].to_numpy()[0]
    reference = truth.reference_nm
    # in a 2 um disk centred 13 um from the device's starting centroid, to the right of the
    # heading as seen on screen (y down): below the path for heading 0
    right = np.array([math.sin(heading), math.cos(heading)])
    centre = start + p.reference_distance_nm * right
    assert np.all(np.hypot(*(reference - centre).T) <= p.reference_cluster_diameter_nm / 2)
    distance = np.hypot(*(reference[:, None] - reference[None, :]).transpose(2, 0, 1))
    assert distance[np.triu_indices(3, 1)].min() >= 600.0  # relaxed from 1500 nm to fit in 2 um
    # the field holds them
    height, width = truth.field_shape_px
    ref = truth.particles[truth.particles["role"] == "reference"]
    margin = 4 * p.sigma_nm / p.pixel_size_nm
    assert ref["x_px"].min() > margin and ref["x_px"].max() < width - 1 - margin
    assert ref["y_px"].min() > margin and ref["y_px"].max() < height - 1 - margin
    # and without stage motion they stay put
    np.testing.assert_allclose(ref[["x_nm", "y_nm"]].to_numpy().reshape(p.n_frames, 3, 2) - reference, 0, atol=1e-9)


def test_a_cluster_keeps_the_minimum_separation_when_it_fits():
    truth = simulate_truth(
        simulation_parameters(
            "small",
            n_reference=4,
            reference_layout="cluster",
            reference_cluster_diameter_nm=8000.0,
            reference_distance_nm=9000.0,
            **QUIET,
        )
    )
    reference = truth.reference_nm
    distance = np.hypot(*(reference[:, None] - reference[None, :]).transpose(2, 0, 1))
    assert distance[np.triu_indices(4, 1)].min() >= truth.parameters.min_separation_nm


def test_device_rocking_turns_only_the_device_and_is_in_the_truth():
    assert all(
        PRESETS[name]["rotation_jitter_urad"] == 0 and PRESETS[name]["device_rocking_urad"] == 66.0
        for name in ("paper", "small")
    )
    truth = simulate_truth(simulation_parameters("small", n_positions=400, n_reference=3, jitter_nm=0.0))
    p, poses, steps = truth.parameters, truth.poses, truth.steps
    assert np.all(poses["camera_dtheta_urad"] == 0)
    np.testing.assert_allclose(poses["observed_theta_urad"], poses["theta_urad"])
    rests = steps[steps["kind"] == "rest"]
    assert np.all(rests["distance_nm"] == 0)
    assert rests["dtheta_urad"].std() == pytest.approx(66.0 * math.sqrt(2), rel=0.12)
    np.testing.assert_allclose(steps["dtheta_urad"], np.diff(poses["theta_urad"]), atol=1e-9)
    xy = truth.particles[["x_nm", "y_nm"]].to_numpy().reshape(p.n_frames, p.n_particles + 3, 2)
    # the references do not move; the device turns about its centroid by the truth's theta
    assert np.all(xy[:, p.n_particles :] == xy[0, p.n_particles :])
    centre = poses[["x_nm", "y_nm"]].to_numpy()
    theta = poses["theta_urad"].to_numpy() * 1e-6
    expected = centre[:, None] + np.einsum("tij,nj->tni", rotation_matrix(-theta), truth.body_nm)
    np.testing.assert_allclose(xy[:, : p.n_particles], expected, atol=1e-6)


#: sha256 of stacks made by the simulator before the unequal particles, gradients, clusters and
#: device rocking existed, and before its image's y pointed down (issue 11): with the new
#: features at their defaults each stack is that one upside down, bit for bit (the presets'
#: device rocking draws what their stage rotation drew, and the mirrored scene has the same
#: angles, counter-clockwise on screen now, and the drift's dy reversed). Stacks with references
#: are not pinned: the references no longer turn with the device, and the band stays below the
#: path on screen. numpy's generators are stable across its versions; a new numpy that changed
#: a stream would change these.
PINNED_STACKS = {
    "small": (dict(), "1de3e5783ad5598ace817f4e0e0afd6d2e96bdad35c402b9cf98033004869dfd"),
    "paper_short": (
        dict(preset="paper", n_positions=20, seed=3, n_transients=1),
        "51db5fba86ae499e43367366f2500efdfe093f0110cb65bdf6f3a71cf6c06bf1",
    ),
    "options": (
        dict(
            n_positions=12,
            device_rocking_urad=0.0,
            rotation_jitter_urad=500.0,
            rgb=True,
            bleach_particles=(1,),
            bleach_start_frame=4,
            drift_nm_per_frame=(0.4, 0.3),
            drift_random_walk_nm=0.5,
            read_noise_e=2.0,
            gain_adu_per_photon=1.7,
            offset_adu=100.0,
            bit_depth=12,
            n_transients=1,
            transient_length_steps=3,
            field_shape_px=(260, 300),
            heading_rad=0.4,
            curvature_rad_per_mm=30.0,
            seed=9,
        ),
        "a4ae86df8c937b5e2a1719791a52318338f06bbdd2cdfabf7fa1f0ce9bdc069d",
    ),
}


@pytest.mark.parametrize("case", sorted(PINNED_STACKS))
def test_stacks_are_the_pinned_ones_upside_down(case):
    overrides, digest = PINNED_STACKS[case]
    stack, _ = simulate(**{"preset": "small", **overrides})
    upside_down = np.ascontiguousarray(stack[:, ::-1])
    assert hashlib.sha256(upside_down.tobytes()).hexdigest() == digest


# ---------------------------------------------------------------------------------------------
# Orientation: counter-clockwise as seen on screen, where y points down (issue 11)
# ---------------------------------------------------------------------------------------------


def _centroids_px(truth):
    """(T, 2) device centroid per frame, from the particles' pixel positions."""
    p = truth.parameters
    xy = truth.particles[["x_px", "y_px"]].to_numpy().reshape(p.n_frames, p.n_particles + p.n_reference, 2)
    return xy[:, : p.n_particles].mean(axis=1)


def test_a_negative_curvature_curves_the_path_down_the_screen_to_the_right_of_travel():
    truth = simulate_truth(
        simulation_parameters(
            "paper", n_positions=300, n_transients=0, step_sd_nm=0.0, curvature_rad_per_mm=-100.0, **QUIET
        )
    )
    centroid = _centroids_px(truth)[:: truth.parameters.frames_per_position]
    step = np.diff(centroid, axis=0)
    assert np.all(step[:, 0] > 0)  # heading 0: forward is +x
    assert np.all(step[:, 1] > 0) and np.all(np.diff(step[:, 1]) > 0)  # turning down, ever more
    assert truth.poses["theta_urad"].iloc[-1] < 0  # clockwise on screen is negative
    # and the paper's own curvature does the same, slightly
    paper = simulate_truth(simulation_parameters("paper", n_transients=0, **QUIET))
    centroid = _centroids_px(paper)
    assert centroid[-1, 1] - centroid[0, 1] > 5  # ~0.5 um down over its 23.6 um path
    bend = np.polyfit(centroid[:, 0], centroid[:, 1], 2)[0]
    # y_px(x_px) bends by -kappa a per px (y down): 1.91e-6 rad/nm times the pitch
    assert bend == pytest.approx(1.91e-6 / 2 * paper.parameters.pixel_size_nm, rel=0.05)


def test_a_positive_heading_moves_up_the_screen():
    truth = simulate_truth(
        simulation_parameters(
            "small", n_positions=10, heading_rad=math.pi / 2, curvature_rad_per_mm=0.0, step_sd_nm=0.0, **QUIET
        )
    )
    step = np.diff(_centroids_px(truth)[::2], axis=0)
    np.testing.assert_allclose(step, [[0.0, -47.3 / truth.parameters.pixel_size_nm]] * 9, atol=1e-9)


@pytest.mark.parametrize(
    "turn",
    [
        dict(step_sd_nm=0.0, curvature_rad_per_mm=1000.0),  # the path's turn: +47 mrad per step
        dict(step_mean_nm=0.0, step_sd_nm=0.0, device_rocking_urad=20000.0),  # the device's rocking
        dict(step_mean_nm=0.0, step_sd_nm=0.0, device_rocking_urad=0.0, rotation_jitter_urad=20000.0),  # the stage
    ],
)
def test_a_positive_rotation_turns_a_particle_right_of_the_centroid_up_the_screen(turn):
    truth = simulate_truth(simulation_parameters("small", n_positions=8, **{**QUIET, **turn}))
    p, poses = truth.parameters, truth.poses
    xy = truth.particles[["x_px", "y_px"]].to_numpy().reshape(p.n_frames, p.n_particles, 2)
    rel = xy - xy.mean(axis=1, keepdims=True)
    right = np.argmax(rel[0, :, 0])
    dtheta = np.diff(poses["observed_theta_urad"].to_numpy())
    dy = np.diff(rel[:, right, 1])
    moved = np.abs(dtheta) > 1000
    assert moved.sum() >= 3 and np.any(dtheta[moved] > 0)
    assert np.all(np.sign(dy[moved]) == -np.sign(dtheta[moved]))  # positive: up (y_px decreases)
    # the exact turn, counter-clockwise on screen: x' = x cos + y sin, y' = -x sin + y cos
    theta = (poses["observed_theta_urad"].to_numpy() - poses["observed_theta_urad"].iloc[0]) * 1e-6
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x0, y0 = rel[0, :, 0][None], rel[0, :, 1][None]
    np.testing.assert_allclose(rel[..., 0], x0 * c + y0 * s, atol=1e-9)
    np.testing.assert_allclose(rel[..., 1], -x0 * s + y0 * c, atol=1e-9)


def test_the_reference_band_lies_below_the_path_on_screen():
    truth = simulate_truth(simulation_parameters("small", n_reference=4, **QUIET))
    p, particles = truth.parameters, truth.particles
    device = particles[particles["role"] == "device"]
    reference = particles[particles["role"] == "reference"]
    assert reference["y_px"].min() > device["y_px"].max()
    assert truth.field_shape_px[0] - 1 - reference["y_px"].max() > 4 * p.sigma_nm / p.pixel_size_nm


# -- memory and disk are estimated before they are allocated (issue 13) -------------------------


def test_a_truth_larger_than_memory_is_refused_before_it_is_drawn(monkeypatch):
    sim = importlib.import_module("napari_mems_kin.simulation.memory")

    with pytest.raises(InputError, match=r"truth of 100000000 positions x 2 frames .* GB of memory, more than"):
        simulate("small", n_positions=100_000_000)  # ~0.7 TB: refused at once, not after minutes
    monkeypatch.setattr(sim, "available_memory_bytes", lambda: 10**4)
    with pytest.raises(InputError, match=r"needs about 0.0717 MB of memory, more than the 0.01 MB available"):
        simulate("small", n_positions=10)


def test_a_stack_larger_than_memory_or_disk_is_refused(monkeypatch, tmp_path):
    import collections

    sim = importlib.import_module("napari_mems_kin.simulation.memory")

    truth = simulate_truth(simulation_parameters("small", n_positions=3))
    needed = sim.stack_bytes(truth)
    assert needed == 6 * truth.field_shape_px[0] * truth.field_shape_px[1] * 2
    frame = truth.field_shape_px[0] * truth.field_shape_px[1] * sim.RENDER_BYTES_PER_PIXEL
    monkeypatch.setattr(sim, "available_memory_bytes", lambda: frame + needed // 2)
    with pytest.raises(InputError, match=r"6x227x229 px stack \(uint16\) needs about 2.29 MB of memory"):
        simulate("small", n_positions=3)
    write_simulation(truth, tmp_path / "streamed")  # frame by frame: a few frames in memory suffice
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(sim.shutil, "disk_usage", lambda path: usage(needed, needed, needed // 3))
    with pytest.raises(
        InputError, match=r"px stack \(uint16\) needs about 0.624 MB of disk in .*, more than the 0.208 MB"
    ):
        write_simulation(truth, tmp_path / "full")
    assert not (tmp_path / "full").exists()


def test_cli_simulate_refuses_bad_values_in_one_line(tmp_path, capsys):
    from napari_mems_kin.cli import main

    cases = [
        ["--photons", "inf"],
        ["--sigma-nm", "inf"],
        ["--seed", "-1"],
        ["--pixel-size", "inf"],
        ["--set", "photons=abc"],
        ["--set", "photons=null"],
        ["--set", "drift_nm_per_frame=5"],
        ["--set", "n_positions=1e9"],
        ["--positions", "100000000"],
        ["--set", "photons=NaN"],
        ["--set", "rgb=5"],
        ["--set", "photns=5"],
        ["--set", "photons"],
    ]
    for case in cases:
        assert main(["simulate", "--preset", "small", "--out", str(tmp_path / "out"), *case]) == 2, case
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and "Traceback" not in err, (case, err)
        assert not (tmp_path / "out").exists()
