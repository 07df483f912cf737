"""The ``napari-mems-kin`` command line (see the project's interface contract).

Every user mistake ends as one line on stderr and exit status 2; nothing here prints a
traceback for a bad flag, a bad value or an unreadable file.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .errors import InputError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are a single line and exit status 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse's API
        raise InputError(f"{message} (see '{self.prog} --help')")


def _parse_value(text: str):
    """A ``--set`` value: JSON if it parses (numbers, true/false, lists), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _simulation_overrides(args: argparse.Namespace) -> dict:
    named = {
        "n_positions": args.positions,
        "seed": args.seed,
        "n_particles": args.particles,
        "n_reference": args.references,
        "photons": args.photons,
        "background_photons": args.background,
        "sigma_nm": args.sigma_nm,
        "pixel_size_nm": args.pixel_size,
        "jitter_nm": args.jitter_nm,
        "frames_per_position": args.frames_per_position,
        "n_transients": args.transients,
        "rgb": True if args.rgb else None,
    }
    overrides = {key: value for key, value in named.items() if value is not None}
    for item in args.set or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set {item!r}: write it as NAME=VALUE, e.g. --set read_noise_e=2")
        overrides[key.strip()] = _parse_value(value)
    return overrides


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .simulate import simulate_truth, simulation_parameters, stack_shape, write_simulation

    params = simulation_parameters(args.preset, **_simulation_overrides(args))
    truth = simulate_truth(params)
    out = write_simulation(truth, args.out, force=args.force)
    shape = "x".join(str(v) for v in stack_shape(truth))
    print(
        f"wrote {out / 'stack.ome.tif'} ({shape}, pixel {params.pixel_size_nm:g} nm) and the truth "
        f"tables truth_poses.csv, truth_steps.csv, truth_particles.csv in {out}"
    )
    return 0


def _frames_option(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    first, sep, last = text.partition(":")
    try:
        return (int(first) if first else 0, int(last) if last else None)
    except ValueError:
        raise InputError(f"--frames {text!r}: write FIRST:LAST with frame numbers, e.g. --frames 0:100") from None


def _localize_options(args: argparse.Namespace) -> dict:
    channel = args.channel
    return {
        "k": args.k,
        "min_area": args.min_area,
        "estimator": args.estimator,
        "psf": args.psf,
        "camera_offset_adu": args.camera_offset,
        "camera_gain_adu_per_photon": args.camera_gain,
        "channel": channel,
        "frames": _frames_option(args.frames),
        "margin_px": args.margin,
        "exclude_edge": args.exclude_edge,
        "absolute_threshold": args.absolute_threshold,
    }


def _cmd_localize(args: argparse.Namespace) -> int:
    from .io import atomic_write_text, open_stack
    from .localize import localize

    out = Path(args.out)
    if out.exists() and not args.force:
        raise InputError(f"{out} already exists; choose another --out file or pass --force to replace it")
    if out.is_dir():
        raise InputError(f"{out} is a folder; give a .csv file for --out")
    stack, metadata_pixel_nm = open_stack(args.stack)
    pixel_size_nm = args.pixel_size if args.pixel_size is not None else metadata_pixel_nm
    if pixel_size_nm is None:
        raise InputError(f"{args.stack} has no pixel size in its metadata; give it with --pixel-size NM")
    options = _localize_options(args)

    def progress(done: int, total: int) -> None:
        if sys.stderr.isatty():
            width = 30
            filled = int(width * done / total)
            print(f"\rlocalize [{'#' * filled}{'.' * (width - filled)}] {done}/{total} frames",
                  end="" if done < total else "\n", file=sys.stderr)

    table = localize(stack, pixel_size_nm=pixel_size_nm, progress=progress, **options)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, table.to_csv(index=False))
    n_frames = table["frame"].nunique() if len(table) else 0
    flagged = int((table["status"] != "converged").sum()) if len(table) else 0
    print(f"wrote {out}: {len(table)} fits in {n_frames} frames ({flagged} not converged or flagged)")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(out=args.out, force=args.force, stream=sys.stdout)


def _not_yet(name: str):
    def run(args: argparse.Namespace) -> int:
        raise InputError(f"'{name}' is not yet available in napari-mems-kin {__version__}; "
                         "use 'simulate', 'localize' or 'demo' for now")

    return run


def _add_localize_options(sub: argparse.ArgumentParser) -> None:
    """The options the contract shares between localize, analyze and batch."""
    sub.add_argument("--pixel-size", type=float, metavar="NM", help="pixel pitch, nm (default: from the file)")
    sub.add_argument("--pixel-size-uncertainty", type=float, default=0.0, metavar="NM")
    sub.add_argument("--channel", choices=["auto", "gray", "red", "green", "blue"], default="auto")
    sub.add_argument("--k", type=float, default=4.0, help="threshold constant: t = b + (m - b) / k")
    sub.add_argument("--min-area", type=int, default=9, metavar="N", help="area opening, pixels (8-connected)")
    sub.add_argument("--estimator", choices=["lsq", "wlsq", "mle"], default="lsq")
    sub.add_argument("--psf", choices=["gaussian", "integrated"], default="gaussian")
    sub.add_argument("--camera-offset", type=float, default=0.0, metavar="ADU")
    sub.add_argument("--camera-gain", type=float, default=1.0, metavar="ADU_PER_PHOTON")
    sub.add_argument("--frames", metavar="FIRST:LAST", help="frame range (default: all)")
    sub.add_argument("--margin", type=int, default=0, metavar="PX", help="pixels added around each ROI")
    sub.add_argument("--exclude-edge", action="store_true", help="drop ROIs touching the frame edge")
    sub.add_argument("--absolute-threshold", type=float, metavar="VALUE", help="threshold instead of b + (m-b)/k")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="napari-mems-kin",
        description="MEMS kinematics by super-resolution fluorescence microscopy (headless).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    sim = commands.add_parser("simulate", help="write a simulated stack and its ground truth")
    sim.add_argument("--preset", choices=["paper", "small"], default="paper")
    sim.add_argument("--positions", type=int, help="actuator positions (frames = positions x frames per position)")
    sim.add_argument("--seed", type=int)
    sim.add_argument("--out", required=True, type=Path, metavar="DIR")
    sim.add_argument("--particles", type=int, help="device particles, eta")
    sim.add_argument("--references", type=int, help="stationary reference particles")
    sim.add_argument("--photons", type=float, help="detected photons per particle per frame, N")
    sim.add_argument("--background", type=float, help="background photons per pixel, b^2")
    sim.add_argument("--sigma-nm", type=float, help="Gaussian PSF standard deviation, nm")
    sim.add_argument("--pixel-size", type=float, help="pixel pitch in the object plane, nm")
    sim.add_argument("--jitter-nm", type=float, help="per-frame stage jitter SD per axis, nm")
    sim.add_argument("--frames-per-position", type=int)
    sim.add_argument("--transients", type=int, help="number of planted step-size transients")
    sim.add_argument("--rgb", action="store_true", help="write RGB (signal in green)")
    sim.add_argument("--set", action="append", metavar="NAME=VALUE",
                     help="any other simulation parameter, e.g. --set read_noise_e=2 (repeatable)")
    sim.add_argument("--force", action="store_true", help="replace the files of an earlier simulation in DIR")
    sim.set_defaults(run=_cmd_simulate)

    demo = commands.add_parser("demo", help="simulate a small paper-like experiment and report it")
    demo.add_argument("--out", type=Path, metavar="DIR", default=None,
                      help="keep the simulated files and results here (default: a temporary folder)")
    demo.add_argument("--force", action="store_true", help="replace earlier results in DIR")
    demo.set_defaults(run=_cmd_demo)

    loc = commands.add_parser("localize", help="Steps 1-3 of the method on every frame: the localization table")
    loc.add_argument("stack", type=Path, help="a TIFF or OME-TIFF stack")
    loc.add_argument("--out", required=True, type=Path, metavar="FILE.csv")
    _add_localize_options(loc)
    loc.add_argument("--force", action="store_true", help="replace FILE.csv if it exists")
    loc.set_defaults(run=_cmd_localize)

    for name, text in (
        ("analyze", "the whole measurement: localize, register, steps, uncertainties"),
        ("batch", "analyze many stacks on a dask cluster"),
    ):
        sub = commands.add_parser(name, help=f"{text} (not yet available)")
        sub.add_argument("args", nargs=argparse.REMAINDER)
        sub.set_defaults(run=_not_yet(name))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        return args.run(args)
    except InputError as error:
        print(f"napari-mems-kin: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        where = f"{error.filename}: " if error.filename else ""
        print(f"napari-mems-kin: error: {where}{error.strerror or error}; check the path and its permissions",
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("napari-mems-kin: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
