"""The reader and the sample data in a real napari viewer (run under Xvfb)."""

import numpy as np
import pytest
import tifffile

from napari_mems_kin.simulation.parameters import simulation_parameters
from napari_mems_kin.simulation.simulator import simulate_truth, write_simulation


@pytest.fixture
def small_stack(tmp_path):
    truth = simulate_truth(simulation_parameters("small", n_positions=3))
    write_simulation(truth, tmp_path)
    return tmp_path / "stack.ome.tif", truth


def test_sample_data_opens_as_a_scaled_image(make_napari_viewer):
    viewer = make_napari_viewer()
    viewer.open_sample("napari-mems-kin", "scratch_drive")
    assert len(viewer.layers) == 1
    layer = viewer.layers[0]
    assert layer.name == "Simulated scratch drive"
    assert layer.data.shape[0] == 80 and layer.data.ndim == 3
    np.testing.assert_allclose(layer.scale, [1.0, 46.82, 46.82])
    assert len(layer.metadata["truth"].particles) == 80 * 6


def test_reader_sets_the_scale_from_the_ome_pixel_size(make_napari_viewer, small_stack):
    path, truth = small_stack
    viewer = make_napari_viewer()
    layers = viewer.open(str(path), plugin="napari-mems-kin")
    assert len(layers) == 1
    layer = layers[0]
    np.testing.assert_allclose(layer.scale, [1.0, truth.parameters.pixel_size_nm, truth.parameters.pixel_size_nm])
    assert layer.data.shape == (6, *truth.field_shape_px)
    assert layer.metadata["pixel_size_nm"] == pytest.approx(46.82)


def test_reader_opens_rgb_and_plain_tiffs(make_napari_viewer, tmp_path):
    rgb_path = tmp_path / "rgb.ome.tif"
    tifffile.imwrite(
        rgb_path,
        np.zeros((3, 16, 20, 3), np.uint8),
        ome=True,
        photometric="rgb",
        metadata={"axes": "TYXS", "PhysicalSizeX": 0.05, "PhysicalSizeY": 0.05},
    )
    plain_path = tmp_path / "plain.tif"
    tifffile.imwrite(plain_path, np.zeros((16, 20), np.uint16))
    viewer = make_napari_viewer()
    (rgb,) = viewer.open(str(rgb_path), plugin="napari-mems-kin")
    assert rgb.rgb
    np.testing.assert_allclose(rgb.scale, [1.0, 50.0, 50.0])
    (plain,) = viewer.open(str(plain_path), plugin="napari-mems-kin")
    np.testing.assert_allclose(plain.scale, [1.0, 1.0])
    assert plain.metadata["pixel_size_nm"] is None


def test_reader_on_a_broken_file_notifies_instead_of_raising(make_napari_viewer, tmp_path):
    from napari_mems_kin._reader import napari_get_reader

    broken = tmp_path / "broken.tif"
    broken.write_bytes(b"II*\x00garbage")
    reader = napari_get_reader(str(broken))
    assert reader is not None
    assert reader(str(broken)) == [(None,)]
    assert napari_get_reader(str(tmp_path / "notes.txt")) is None
    assert broken.read_bytes() == b"II*\x00garbage"
