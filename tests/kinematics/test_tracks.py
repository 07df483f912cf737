"""Tracks and bodies: which tracks are the device and which the references, drawn or found."""

import pytest

from napari_mems_kin import analyze, simulate

PIXEL_NM = 46.82


def test_automatic_roles_survive_drift():
    """References move with the stage drift too: roles come from rigid co-motion, not distance moved."""
    stack, truth = simulate("small", n_positions=30, seed=2, n_reference=4, drift_nm_per_frame=(3, -2))
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    assert result.summary["n_device_particles"] == 6 and result.summary["n_reference_particles"] == 4
    true_mean = truth.steps.loc[truth.steps["kind"] == "step", "distance_nm"].mean()
    assert result.summary["step_mean_nm"] == pytest.approx(true_mean, abs=1.0)


def test_a_short_run_passing_by_references_keeps_them_apart():
    """In a short run a device barely changes its distance to a reference it passes: the roles
    must come from moving together, not from a distance that happened to stay put."""
    for positions in (12, 20):
        stack, truth = simulate("small", n_positions=positions, seed=2, n_reference=3)
        result = analyze(stack, pixel_size_nm=PIXEL_NM)
        assert result.summary["n_device_particles"] == 6 and result.summary["n_reference_particles"] == 3
        true_mean = truth.steps.loc[truth.steps["kind"] == "step", "distance_nm"].mean()
        assert result.summary["step_mean_nm"] == pytest.approx(true_mean, abs=1.0)


def _fits(tracks, se_nm: float = 1.0, seed: int = 0):
    """A localization table of tracks ``particle, frame, x_px, y_px`` (positions given a noise of
    ``se_nm``, the fits' SEs), each fit keeping its ``track``."""
    import numpy as np
    import pandas as pd

    rng = np.random.default_rng(seed)
    t = tracks.sort_values(["frame", "particle"]).reset_index(drop=True)
    x_nm = t["x_px"].to_numpy() * PIXEL_NM + rng.normal(0, se_nm, len(t))
    y_nm = t["y_px"].to_numpy() * PIXEL_NM + rng.normal(0, se_nm, len(t))
    from napari_mems_kin.localization.schema import empty_localizations

    columns = {c: np.nan for c in empty_localizations().columns}
    return pd.DataFrame(
        {
            **columns,
            "frame": t["frame"].to_numpy(),
            "x_px": x_nm / PIXEL_NM,
            "y_px": y_nm / PIXEL_NM,
            "x_nm": x_nm,
            "y_nm": y_nm,
            "x_se_nm": se_nm,
            "y_se_nm": se_nm,
            "status": "converged",
            "roi_x0": t["particle"].to_numpy(),
            "roi_y0": 0,
            "roi_x1": t["particle"].to_numpy() + 1,
            "roi_y1": 1,
            "track": t["particle"].to_numpy(),
        }
    )


def _bodies_of_tracks(result_table):
    linked = result_table[result_table["particle"] >= 0]
    return linked.groupby("track")["body"].agg(lambda s: s.mode()[0])


def test_partial_tracks_join_the_body_they_move_with_and_only_that():
    import numpy as np
    import pandas as pd

    from napari_mems_kin.kinematics.bodies import analyze_bodies
    from napari_mems_kin.kinematics.tracks import link_tracks

    rng = np.random.default_rng(0)
    n_frames, body = 80, rng.uniform(-4000, 4000, (6, 2))
    rows = []
    for f in range(n_frames):
        shift = np.array([47.0 * (f // 2), 0.0])
        for k, b in enumerate(body):
            rows.append((k, f, *((b + shift + 10000) / PIXEL_NM)))
    for f in range(30, 36):  # stationary dirt seen in 6 frames while the device moves 140 nm
        rows.append((6, f, *(np.array([10705.0, 16000.0]) / PIXEL_NM)))
    for f in range(60, 80):  # a device particle arriving late
        rows.append((7, f, *(np.array([12000 + 47.0 * (f // 2), 9000.0]) / PIXEL_NM)))
    fits = _fits(pd.DataFrame(rows, columns=["particle", "frame", "x_px", "y_px"]))
    fits["particle"] = link_tracks(fits["frame"], fits["x_nm"], fits["y_nm"], 500.0, unlink=False)
    analysis = analyze_bodies(fits, np.arange(n_frames), 2)
    bodies = _bodies_of_tracks(analysis.table)
    assert (bodies[[0, 1, 2, 3, 4, 5, 7]] == "device").all()
    assert 6 not in bodies.index or bodies[6] != "device"


def test_a_long_run_that_turns_stays_one_body():
    """The paper's run: 500 positions along 23 um turning ~45 mrad. The vectors between particles
    15 um apart turn by ~700 nm over the run, all by the same angle: one body, not ten."""
    import numpy as np

    from napari_mems_kin.kinematics.bodies import analyze_bodies
    from napari_mems_kin.simulation.parameters import simulation_parameters
    from napari_mems_kin.simulation.simulator import simulate_truth

    truth = simulate_truth(simulation_parameters("paper", n_transients=0, seed=0))
    particles = truth.particles
    tracks = particles.assign(x_px=particles["x_nm"] / PIXEL_NM, y_px=particles["y_nm"] / PIXEL_NM)
    fits = _fits(tracks[["particle", "frame", "x_px", "y_px"]])
    fits["particle"] = fits["track"]
    analysis = analyze_bodies(fits, np.arange(truth.parameters.n_frames), 2)
    assert len(analysis.bodies) == 1 and analysis.bodies["particles"].iloc[0] == truth.parameters.n_particles


def _moving_and_still_tracks():
    """Three device tracks moving 2 px per frame along x from x = 10 (x = 90 on frame 40), a
    stationary track where the device starts, and a stationary one further down."""
    import pandas as pd

    rows = [(k, f, 10.0 + 2 * f, 20.0 + 5 * k) for k in range(3) for f in range(51)]
    rows += [(3, f, 10.0, 25.0) for f in range(51)]
    rows += [(4, f, 12.0, 60.0) for f in range(51)]
    return pd.DataFrame(rows, columns=["particle", "frame", "x_px", "y_px"])


FAR_AWAY = [(500.0, 500.0, 510.0, 510.0)]  # a reference region holding nothing


def _drawn(tracks, **regions):
    """Each track's body when the regions are drawn (one frame a position, a device measured)."""
    import numpy as np

    from napari_mems_kin.config.parameters import Parameters
    from napari_mems_kin.pipeline import analyze_localizations

    params = Parameters.from_mapping(
        {"pixel_size_nm": PIXEL_NM, "frames_per_position": 1, "mode": "actuator", **regions}
    )
    result = analyze_localizations(_fits(tracks), params, np.arange(51))
    return _bodies_of_tracks(result.localizations)


def test_regions_on_a_later_frame_take_the_tracks_where_they_are_on_that_frame():
    tracks = _moving_and_still_tracks()
    on_40 = (85.0, 10.0, 95.0, 40.0)  # around the device on frame 40
    bodies = _drawn(tracks, device_roi=on_40, reference_rois=[(0.0, 50.0, 20.0, 80.0)], roi_frame=40)
    assert list(bodies[[0, 1, 2, 4]]) == ["device"] * 3 + ["substrate"] and bodies[3] != "device"
    # the same rectangle read on the first positions holds nothing of the device: refused
    with pytest.raises(Exception, match="holds no particle"):
        _drawn(tracks, device_roi=on_40, reference_rois=FAR_AWAY)
    # and roi_frame None is each track's first position: the start holds the device and the dirt
    on_0 = (5.0, 10.0, 15.0, 40.0)
    bodies = _drawn(tracks, device_roi=on_0)
    assert list(bodies[[0, 1, 2, 3]]) == ["device"] * 4 and bodies[4] != "device"
    assert bodies.equals(_drawn(tracks, device_roi=on_0, roi_frame=0))


def test_a_track_absent_on_the_regions_frame_is_taken_on_its_nearest_frame():
    import pandas as pd

    from napari_mems_kin.kinematics.tracks import region_positions

    rows = [(0, f, 10.0 + 2 * f, 20.0) for f in range(51) if not 39 <= f <= 41]  # x 86 on 38, 94 on 42
    rows += [(1, f, 10.0 + 2 * f, 30.0) for f in range(31)]  # ends on frame 30 at x 70
    rows += [(2, f, 10.0 + 2 * f, 40.0) for f in range(45, 51)]  # starts on frame 45 at x 100
    tracks = pd.DataFrame(rows, columns=["particle", "frame", "x_px", "y_px"]).sample(frac=1.0, random_state=0)
    positions = region_positions(tracks, 40)
    assert positions["x_px"].tolist() == [86.0, 70.0, 100.0]  # a tie (38 and 42) takes the earlier frame
    assert region_positions(tracks)["x_px"].tolist() == [10.0, 10.0, 100.0]


def test_continued_tracks_are_the_tracks_linking_the_whole_run_would_make():
    """Live mode links the frames after an analysis to its tracks (:func:`continue_tracks`): each
    point joins the track that linking the whole run would have put it in; a particle the tracks
    never held, or a point beyond reach, joins none."""
    import numpy as np

    from napari_mems_kin.kinematics.tracks import continue_tracks, link_tracks

    rng = np.random.default_rng(4)
    places = np.array([(x, y) for x in range(0, 5000, 1000) for y in range(0, 3000, 1000)], float)  # 15
    frames, xy = [], []
    for frame in range(60):
        here = places + frame * np.array([6.0, -3.0]) + rng.normal(0, 2.0, places.shape)
        seen = rng.random(len(places)) > 0.15  # blinking: a track is missing in some frames
        if frame >= 45:
            here = np.vstack([here, [20000.0, 20000.0]])  # a particle that appears late
            seen = np.append(seen, True)
        frames += [frame] * int(seen.sum())
        xy.append(here[seen])
    frames, xy = np.array(frames), np.vstack(xy)
    whole = link_tracks(frames, xy[:, 0], xy[:, 1], 200.0, unlink=False)
    early = frames < 30
    first = link_tracks(frames[early], xy[early, 0], xy[early, 1], 200.0, unlink=False)
    assert (first == whole[early]).all()
    ids = np.unique(first)
    last = np.array([xy[early][first == i][-1] for i in ids])  # each track's last position
    later = continue_tracks(frames[~early], xy[~early, 0], xy[~early, 1], 200.0, last, ids * 10)
    new_track = ~np.isin(whole[~early], ids)
    assert new_track.sum() == 15  # the late particle, in frames 45-59
    assert (later[new_track] == -1).all()
    assert (later[~new_track] == 10 * whole[~early][~new_track]).all()  # the ids given, as linking gave them
    # nothing to join, or nothing to link
    assert (continue_tracks(frames[~early], xy[~early, 0], xy[~early, 1], 200.0, np.zeros((0, 2)), []) == -1).all()
    assert len(continue_tracks([], [], [], 200.0, last, ids)) == 0
