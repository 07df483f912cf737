"""Monte Carlo coverage of the stage-stability estimates over several simulated stages.

Run: ``.venv/bin/python benchmarks/mc_stability.py [--seeds 200] [--frames 240]``

For each stage (white jitter, random walk, drift), ``--seeds`` tables of 20 unequal beads are
simulated (:func:`~napari_mems_kin.simulation.stability.simulate_stability_table`), registered
(every bead a device particle, its true id as the track) and measured; printed per stage: the
share of seeds whose 68.3 % Allan interval holds the analytic deviation at each tau
(:func:`~napari_mems_kin.kinematics.stability.allan_variance_model`, the white part the jitter and the
poses' propagated SE in quadrature), and the share whose drift lies within 1 SE of the truth,
with the HAC SE's share beside it.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from napari_mems_kin.kinematics import registration
from napari_mems_kin.kinematics.stability import allan_deviation, allan_variance_model, drift_rate, stage_table
from napari_mems_kin.simulation.stability import simulate_stability_table

#: (jitter_nm, random_walk_nm, drift_nm_per_frame)
STAGES = [
    (1.0, 0.3, (0.05, -0.03)),
    (1.0, 0.0, (0.05, -0.03)),
    (0.0, 0.3, (0.05, -0.03)),
    (2.0, 0.05, (0.02, 0.0)),
]


def coverage(jitter_nm: float, walk_nm: float, drift: tuple[float, float], seeds: int, frames: int) -> dict:
    allan: dict[tuple[str, int], list[bool]] = {}
    within, hac = [], []
    for seed in range(seeds):
        table, _ = simulate_stability_table(
            n_frames=frames, seed=seed, jitter_nm=jitter_nm, random_walk_nm=walk_nm, drift_nm_per_frame=drift
        )
        table["particle"] = table["bead"]
        table["role"] = "device"
        poses, _ = registration.device_poses(table, np.arange(frames), [])
        stage = stage_table(poses)
        rate = drift_rate(stage)
        for axis, d in zip("xy", drift):
            white = math.sqrt(jitter_nm**2 + float(np.mean(stage[f"{axis}_se_nm"] ** 2)))
            for entry in allan_deviation(stage):
                true = math.sqrt(allan_variance_model(entry["tau_frames"], white, walk_nm, d))
                allan.setdefault((axis, entry["tau_frames"]), []).append(
                    entry[f"{axis}_low_nm"] <= true <= entry[f"{axis}_high_nm"]
                )
            error = abs(rate[f"{axis}_nm_per_frame"] - d)
            within.append(error <= rate[f"{axis}_se_nm_per_frame"])
            hac.append(error <= rate[f"{axis}_hac_se_nm_per_frame"])
    return {
        "allan": {key: (float(np.mean(v)), len(v)) for key, v in sorted(allan.items())},
        "drift": float(np.mean(within)),
        "hac": float(np.mean(hac)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--frames", type=int, default=240)
    args = parser.parse_args()
    for jitter_nm, walk_nm, drift in STAGES:
        start = time.perf_counter()
        result = coverage(jitter_nm, walk_nm, drift, args.seeds, args.frames)
        print(
            f"jitter {jitter_nm} nm, walk {walk_nm} nm/frame^1/2, drift {drift} nm/frame "
            f"({time.perf_counter() - start:.0f} s)"
        )
        for axis in "xy":
            cells = [
                f"{tau}: {share:.3f}" + ("" if n == args.seeds else f" ({n})")
                for (a, tau), (share, n) in result["allan"].items()
                if a == axis
            ]
            print(f"  Allan coverage {axis} (tau frames: share): " + ", ".join(cells))
        print(f"  drift within 1 SE: {result['drift']:.3f}; HAC SE: {result['hac']:.3f}")


if __name__ == "__main__":
    main()
