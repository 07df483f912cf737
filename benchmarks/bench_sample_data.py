"""Time napari's "Simulated scratch drive" sample: generation alone, and opened in a viewer.

Run under a display (``xvfb-run -a .venv/bin/python benchmarks/bench_sample_data.py``). The
target is under 2 s from the menu click to the layer in the viewer.
"""

import time


def main(repeats: int = 3) -> None:
    from napari_mems_kin._sample_data import make_scratch_drive_sample

    make_scratch_drive_sample()  # warm imports
    generation = []
    for _ in range(repeats):
        started = time.perf_counter()
        make_scratch_drive_sample()
        generation.append(time.perf_counter() - started)

    import napari

    viewer = napari.Viewer(show=False)
    opening = []
    for _ in range(repeats):
        viewer.layers.clear()
        started = time.perf_counter()
        viewer.open_sample("napari-mems-kin", "scratch_drive")
        opening.append(time.perf_counter() - started)
    viewer.close()
    print(f"sample generation: best {min(generation):.3f} s of {repeats}")
    print(f"open_sample in a viewer: best {min(opening):.3f} s, worst {max(opening):.3f} s (target < 2 s)")


if __name__ == "__main__":
    main()
