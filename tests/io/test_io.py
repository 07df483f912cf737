"""Reading stacks and their pixel size from OME-TIFF, ImageJ TIFF and plain TIFF."""

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import InputError
from napari_mems_kin.io.ome import read_pixel_size_nm, write_ome_tiff
from napari_mems_kin.io.stacks import open_stack


def test_ome_tiff_round_trip_is_memory_mapped(tmp_path):
    data = np.arange(3 * 8 * 9, dtype=np.uint16).reshape(3, 8, 9)
    path = write_ome_tiff(tmp_path / "s.ome.tif", iter(data), data.shape, data.dtype, 46.82)
    stack, pitch = open_stack(path)
    assert pitch == pytest.approx(46.82)
    assert isinstance(stack, np.memmap)
    np.testing.assert_array_equal(stack, data)
    assert not list(tmp_path.glob("*.partial"))


def test_ome_micrometre_units_and_rgb(tmp_path):
    data = np.zeros((2, 5, 6, 3), np.uint8)
    path = tmp_path / "rgb.ome.tif"
    tifffile.imwrite(
        path, data, ome=True, photometric="rgb", metadata={"axes": "TYXS", "PhysicalSizeX": 0.1, "PhysicalSizeY": 0.1}
    )
    stack, pitch = open_stack(path)
    assert stack.shape == (2, 5, 6, 3)
    assert pitch == pytest.approx(100.0)


def test_imagej_resolution_in_microns(tmp_path):
    path = tmp_path / "ij.tif"
    tifffile.imwrite(
        path,
        np.zeros((4, 5, 6), np.uint16),
        imagej=True,
        resolution=(1 / 0.05, 1 / 0.05),
        metadata={"unit": "um", "axes": "TYX"},
    )
    assert read_pixel_size_nm(path) == pytest.approx(50.0)


def test_plain_tiff_has_no_pixel_size(tmp_path):
    path = tmp_path / "plain.tif"
    tifffile.imwrite(path, np.zeros((5, 6), np.float32))
    stack, pitch = open_stack(path)
    assert pitch is None and stack.shape == (5, 6)


def test_unreadable_and_missing_files_are_input_errors(tmp_path):
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"this is not a tiff")
    with pytest.raises(InputError, match="not a readable TIFF"):
        open_stack(junk)
    with pytest.raises(InputError, match="no such file"):
        open_stack(tmp_path / "missing.tif")
    good = write_ome_tiff(tmp_path / "t.ome.tif", np.ones((4, 64, 64), np.uint16), (4, 64, 64), np.uint16, 40.0)
    truncated = tmp_path / "truncated.tif"
    truncated.write_bytes(good.read_bytes()[:5000])
    with pytest.raises(InputError):
        stack, _ = open_stack(truncated)
        np.asarray(stack).sum()


def test_compressed_stack_opens_lazily_and_localizes_the_same(tmp_path):
    from napari_mems_kin import localize, simulate

    stack, _ = simulate("small", n_positions=3, seed=2)
    path = tmp_path / "compressed.tif"
    tifffile.imwrite(path, stack, compression="zlib")
    lazy, _ = open_stack(path)
    assert not isinstance(lazy, np.ndarray) and lazy.shape == stack.shape and lazy.dtype == stack.dtype
    assert lazy.chunks[0] == (1,) * stack.shape[0]  # one frame per chunk: read page by page
    np.testing.assert_array_equal(np.asarray(lazy[4]), stack[4])
    pd.testing.assert_frame_equal(localize(lazy, pixel_size_nm=46.82), localize(stack, pixel_size_nm=46.82))
