"""Make the Picasso fixture ``small_seed1_locs.hdf5`` (+ ``.yaml``) of ``tests/io/test_tables.py``.

Two interpreters, because Picasso (``picassosr``) is not installed beside our package:

    PYTHONPATH=src .venv/bin/python tests/data/picasso/make_fixture.py simulate /tmp/small_seed1.tif
    /work/bench-venv/bin/python tests/data/picasso/make_fixture.py picasso /tmp/small_seed1.tif tests/data/picasso/small_seed1_locs.hdf5

The first simulates ``simulate(preset="small", n_positions=20, seed=1)`` (uint16, gain 1, offset
0, pixel 46.82 nm) and writes it as a plain TIFF; the second localizes that TIFF with Picasso's
own ``localize`` (identification by net gradient, box 15, then ``gausslq``) and saves it with
``picasso.io.save_locs``, which writes the HDF5 ``locs`` dataset and the YAML beside it.
"""

import sys

#: The simulation the test regenerates: keep in step with tests/io/test_tables.py.
SIMULATION = dict(preset="small", n_positions=20, seed=1)
PIXEL_SIZE_NM = 46.82
CAMERA = {"Baseline": 0, "Sensitivity": 1, "Gain": 1, "Pixelsize": PIXEL_SIZE_NM, "Quantum Efficiency": 1}
IDENTIFICATION = {"Min. Net Gradient": 20000.0, "Box Size": 15}


def simulate_tiff(path: str) -> None:
    import tifffile

    from napari_mems_kin import simulate

    stack, truth = simulate(**SIMULATION)
    assert truth.parameters.pixel_size_nm == PIXEL_SIZE_NM
    tifffile.imwrite(path, stack)


def picasso_locs(tiff: str, out: str) -> None:
    from picasso import io as picasso_io
    from picasso import localize as picasso_localize

    movie, movie_info = picasso_io.load_movie(tiff)
    locs, info = picasso_localize.localize(movie, camera_info=CAMERA, identification_parameters=IDENTIFICATION,
                                           movie_info=movie_info, threaded=False)
    picasso_io.save_locs(out, locs, info)
    print(f"wrote {out}: {len(locs)} localizations in {movie_info[0]['Frames']} frames")


if __name__ == "__main__":
    if sys.argv[1] == "simulate":
        simulate_tiff(sys.argv[2])
    elif sys.argv[1] == "picasso":
        picasso_locs(sys.argv[2], sys.argv[3])
    else:
        sys.exit(__doc__)
