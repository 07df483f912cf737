"""Fits per second of ``fit_rois`` beside a per-ROI scipy loop and Picasso, on the same spots.

Run: ``.venv/bin/python benchmarks/bench_fit.py`` after ``pip install -e .[bench]`` (Picasso,
``picassosr``, is optional: without it only the scipy column is printed).

Two cases, both from the simulator:
- ``paper``: the paper's optics (sigma = 160 nm on 46.82 nm pixels, 3.4 px; N = 257 000,
  b^2 = 15) in 15 x 15 px ROIs;
- ``low``: sigma = 1 px, N = 2 000, b^2 = 15, in 7 x 7 px ROIs.

Every engine gets the same spots (in photons; float32 for Picasso, as it takes them) and the
same threads (numba's thread count, all cores by default: Picasso's ``fit_spots_async`` is given
as many, where its own default is 75 % of the cores). Each engine computes its own seeds inside
the timed call: ``fit_rois(spots)`` its eq. (4) seeds, Picasso ``initial_parameters_gauss``; the
fits from seeds given beforehand are timed too. Picasso runs at its own default tolerance and
iteration cap, as it ships; ours and scipy at the paper's 1e-6 tolerances. Each rate is the best
of a few interleaved rounds (every engine once a round), measured in one run; the ratios are
printed, and a summary of both cases at the end.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np
from scipy.optimize import least_squares

from napari_mems_kin import fit_rois, simulate
from napari_mems_kin.localization.seed import default_initial

CASES = {
    "paper": dict(overrides=dict(), box=15),
    "low": dict(overrides=dict(photons=2000.0, sigma_nm=46.82, min_separation_nm=800.0), box=7),
}


def make_spots(case: str, n_spots: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(n, box, box) float64 photons centred near simulated particles, and their true offsets."""
    spec = CASES[case]
    positions = max(2, n_spots // (2 * 10) + 1)
    stack, truth = simulate(
        "paper",
        n_positions=positions,
        seed=seed,
        jitter_nm=0.0,
        rotation_jitter_urad=0.0,
        device_rocking_urad=0.0,
        n_transients=0,
        **spec["overrides"],
    )
    half = spec["box"] // 2
    spots, true_xy = [], []
    for row in truth.particles.itertuples():
        cx, cy = int(round(row.x_px)), int(round(row.y_px))
        spots.append(stack[row.frame, cy - half : cy + half + 1, cx - half : cx + half + 1])
        true_xy.append((row.x_px - cx + half, row.y_px - cy + half))
        if len(spots) == n_spots:
            break
    return np.asarray(spots, np.float64), np.asarray(true_xy)


def best_rate(function, n_items: int, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - started)
    return n_items / best


def scipy_loop(spots: np.ndarray, initial: np.ndarray) -> np.ndarray:
    n, h, w = spots.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)

    def residual(p, z):
        a, s, x0, y0, c = p
        return (a * np.exp(-((xs - x0) ** 2 + (ys - y0) ** 2) / (2 * s * s)) + c - z).ravel()

    return np.array(
        [least_squares(residual, initial[i], args=(spots[i],), method="lm", xtol=1e-6, ftol=1e-6).x for i in range(n)]
    )


def picasso_fitters(n_threads: int):
    """Picasso's CPU fitter (``picasso.fitting.gaussfit``, SPHERICAL, least squares, its default
    tolerance and iteration cap) on ``n_threads`` threads, or None without ``picassosr``.

    Returns ``(seeds, fit)``: ``seeds(spots32)`` is Picasso's own ``initial_parameters_gauss``;
    ``fit(spots32, theta0)`` runs ``fit_spots_async`` on ``n_threads`` worker threads (its
    default, ``picasso.lib.n_workers()``, is 75 % of the cores: 1 thread on a 2-core machine)
    and waits for it.
    """
    try:
        from picasso.fitting import gaussfit, seeds
    except ImportError:
        return None

    def initial(spots32):
        return seeds.initial_parameters_gauss(spots32, spots32.shape[1], spherical=True)

    def fit(spots32, theta0, threads=n_threads):
        handle = gaussfit.fit_spots_async(gaussfit.SPHERICAL, spots32, theta0, n_threads=threads)
        while not handle.finished():
            time.sleep(0.0002)
        return handle.results()

    return initial, fit


def interleaved_best_rates(functions: dict, n_items: int, rounds: int) -> dict:
    """Best rate of each function over ``rounds`` rounds that run every function once in turn.

    Interleaving keeps a slow spell of this shared machine from landing on one engine only.
    """
    best = {name: np.inf for name in functions}
    for _ in range(rounds):
        for name, function in functions.items():
            started = time.perf_counter()
            function()
            best[name] = min(best[name], time.perf_counter() - started)
    return {name: n_items / seconds for name, seconds in best.items()}


def run(case: str, n_spots: int, n_scipy: int, repeats: int) -> dict:
    spots, true_xy = make_spots(case, n_spots)
    initial = default_initial(spots)
    n_threads = numba.get_num_threads()
    fit_rois(spots[:4], initial[:4])  # compile / load the numba cache
    fit_rois(spots[:4])
    # each engine computes its own seeds inside the timed call ("with seeds"), and is timed on
    # seeds computed beforehand too ("fits only")
    functions = {"ours_with_seeds": lambda: fit_rois(spots), "ours": lambda: fit_rois(spots, initial)}
    fitters = picasso_fitters(n_threads)
    if fitters is not None:
        from picasso.lib import n_workers

        picasso_initial, picasso_fit = fitters
        spots32 = np.ascontiguousarray(spots, np.float32)  # Picasso's spots are float32 photons
        theta0 = picasso_initial(spots32)
        picasso_fit(spots32[:4], theta0[:4])
        # Picasso on as many threads as ours and on its default count (fewer, on few cores): its
        # workers claim spots one at a time under a Python lock, so more threads can be slower
        picasso_threads = sorted({n_threads, n_workers()})
        for t in picasso_threads:
            functions[f"picasso_with_seeds_{t}"] = lambda t=t: picasso_fit(spots32, picasso_initial(spots32), t)
            functions[f"picasso_{t}"] = lambda t=t: picasso_fit(spots32, theta0, t)
    rates = interleaved_best_rates(functions, len(spots), repeats)
    ours, ours_with_seeds = rates["ours"], rates["ours_with_seeds"]
    scipy_rate = best_rate(lambda: scipy_loop(spots[:n_scipy], initial[:n_scipy]), n_scipy, 1)

    result = fit_rois(spots, initial)
    reference = scipy_loop(spots[:n_scipy], initial[:n_scipy])
    agreement = np.abs(result[["x_px", "y_px"]].to_numpy()[:n_scipy] - reference[:, 2:4]).max()
    print(
        f"\n== {case}: {len(spots)} spots of {spots.shape[1]}x{spots.shape[2]} px, "
        f"best of {repeats} interleaved rounds, {n_threads} threads each =="
    )
    print(f"fit_rois (lsq, tol 1e-6, seeds computed)   : {ours_with_seeds:12.0f} fits/s")
    print(
        f"fit_rois (lsq, tol 1e-6, eq.4 seeds given) : {ours:12.0f} fits/s   "
        f"mean {result['iterations'].mean():.2f} iterations"
    )
    print(
        f"scipy least_squares lm loop (tol 1e-6)     : {scipy_rate:12.0f} fits/s   "
        f"ours/scipy = {ours / scipy_rate:7.1f}x"
    )
    print(f"max |x,y ours - scipy| over {n_scipy} spots: {agreement:.2e} px")
    precision = np.std(result[["x_px", "y_px"]].to_numpy() - true_xy, axis=0).mean()
    print(f"SD of fitted x,y about the truth            : {precision:.4f} px")
    summary = dict(case=case, box=spots.shape[1], ours=ours_with_seeds, ours_fits=ours, threads=n_threads)
    if fitters is None:
        print("Picasso (picassosr) not installed: pip install -e .[bench] for that column")
        return summary
    for t in picasso_threads:
        print(
            f"Picasso SPHERICAL, {t} thread(s), seeds computed: {rates[f'picasso_with_seeds_{t}']:9.0f} fits/s   "
            f"seeds given: {rates[f'picasso_{t}']:9.0f} fits/s"
        )
    # Picasso's best thread count (at most ours), with and without its seeds
    picasso_with_seeds = max(rates[f"picasso_with_seeds_{t}"] for t in picasso_threads)
    picasso = max(rates[f"picasso_{t}"] for t in picasso_threads)
    thetas, _, _, picasso_iterations = picasso_fit(spots32, theta0)
    picasso_precision = np.std(thetas[:, 1:3] - true_xy, axis=0).mean()
    print(
        f"Picasso best, its seeds computed           : {picasso_with_seeds:12.0f} fits/s   "
        f"ours/picasso = {ours_with_seeds / picasso_with_seeds:5.2f}x"
    )
    print(
        f"Picasso best, its seeds given              : {picasso:12.0f} fits/s   "
        f"ours/picasso = {ours / picasso:5.2f}x   "
        f"mean {picasso_iterations.mean():.2f} iterations"
    )
    print(f"Picasso SD of x,y about the truth          : {picasso_precision:.4f} px")
    summary.update(picasso=picasso_with_seeds, picasso_fits=picasso)
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spots", type=int, default=20000)
    parser.add_argument("--scipy-spots", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--case", choices=[*CASES, "all"], default="all")
    args = parser.parse_args()
    summaries = [
        run(case, args.spots, args.scipy_spots, args.repeats) for case in (CASES if args.case == "all" else [args.case])
    ]
    print("\n== fits/s, each engine computing its own seeds inside the timed call, same threads, one run ==")
    for row in summaries:
        line = f"{row['box']:2d}x{row['box']:<2d} px ({row['case']}): ours {row['ours']:9.0f}"
        if "picasso" in row:
            line += f"   Picasso {row['picasso']:9.0f}   ratio {row['ours'] / row['picasso']:5.2f}x"
            seeded = row["ours_fits"] / row["picasso_fits"]
            line += f"   (seeds given: {row['ours_fits']:.0f} / {row['picasso_fits']:.0f} = {seeded:.2f}x)"
        print(line)


if __name__ == "__main__":
    main()
