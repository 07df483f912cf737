"""How often ``--mode auto`` calls a still stage actuated, and finds small steps, by Monte Carlo.

Run: ``.venv/bin/python benchmarks/mc_actuation.py [--seeds 600]``

Still stages: white jitter 2 nm, a random walk of 0.5 nm a frame and a drift of (0.5, -0.3) nm a
frame, at 40, 100, 240 and 1000 frames and 2 or 3 frames a position; the share of seeds that
:func:`~napari_mems_kin.kinematics.steps.actuation_evidence` calls actuated (a false call). Then devices
stepping 1.6 nm (SD 0.3) under 0.9 nm of jitter per axis at 2 frames a position, the share found.
"""

import argparse

import numpy as np
import pandas as pd

from napari_mems_kin.kinematics.steps import actuation_evidence


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=600)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"still stage called actuated ({args.seeds} seeds each)")
    for n in (40, 100, 240, 1000):
        for count in (2, 3):
            calls = 0
            for _ in range(args.seeds):
                t = np.arange(n)
                xy = rng.normal(0, 2, (n, 2)) + np.cumsum(rng.normal(0, 0.5, (n, 2)), axis=0) + t[:, None] * [0.5, -0.3]
                calls += (
                    actuation_evidence(pd.DataFrame({"frame": t, "x_nm": xy[:, 0], "y_nm": xy[:, 1]}), count)
                    is not None
                )
            print(f"  {n:5d} frames, {count} a position: {calls / args.seeds:6.2%}")
    print("1.6 nm steps under 0.9 nm jitter, 2 frames a position, found")
    for positions in (30, 100, 500):
        found = 0
        for _ in range(args.seeds):
            n = 2 * positions
            t = np.arange(n)
            steps = np.concatenate([[0.0], rng.normal(1.6, 0.3, positions - 1)])
            x = np.repeat(np.cumsum(steps), 2) + rng.normal(0, 0.9, n)
            y = rng.normal(0, 0.9, n)
            found += actuation_evidence(pd.DataFrame({"frame": t, "x_nm": x, "y_nm": y}), 2) is not None
        print(f"  {positions:4d} positions: {found / args.seeds:6.2%}")


if __name__ == "__main__":
    main()
