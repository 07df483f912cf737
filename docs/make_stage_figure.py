"""The stability figure of docs/stability.md: a simulated ThunderSTORM bead table analysed in stability mode.

Run: ``.venv/bin/python docs/make_stage_figure.py`` (writes ``docs/images/stage_stability.png``).
20 beads, 240 frames 0.5 s apart, 10 % of the detections dropped, 5 % spurious, blinking beads;
0.5 nm/frame drift in x, -0.3 in y, a 0.5 nm random walk and 2 nm of jitter per frame.
"""

import tempfile
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from napari_mems_kin.io.tables import read_localization_table, write_thunderstorm_csv
from napari_mems_kin.pipeline import analyze_table
from napari_mems_kin.results.figures import draw_allan_deviation, draw_stage_drift
from napari_mems_kin.simulation.stability import simulate_stability_table


def main() -> None:
    table, _ = simulate_stability_table(
        n_beads=20,
        n_frames=240,
        drift_nm_per_frame=(0.5, -0.3),
        random_walk_nm=0.5,
        jitter_nm=2.0,
        drop_fraction=0.1,
        spurious_fraction=0.05,
        blink=0.1,
        seed=4,
    )
    with tempfile.TemporaryDirectory() as folder:
        path = write_thunderstorm_csv(table.drop(columns="bead"), Path(folder) / "beads.csv", 100.0)
        result = analyze_table(read_localization_table(path, pixel_size_nm=100.0), frame_interval_s=0.5)
    figure = Figure(figsize=(11, 4.2), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    drift, allan = figure.subplots(1, 2)
    draw_stage_drift(drift, result.stage, 0.5)
    draw_allan_deviation(allan, result.summary["stage_allan_deviation"])
    out = Path(__file__).resolve().parent / "images" / "stage_stability.png"
    figure.savefig(out)
    print(f"wrote {out} ({result.summary['mode']} mode)")


if __name__ == "__main__":
    main()
