"""The ``napari-mems-kin`` command line (see the project's interface contract).

Every user mistake ends as one line on stderr and exit status 2; nothing here prints a
traceback for a bad flag, a bad value or an unreadable file.
"""

from __future__ import annotations

import argparse
import functools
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


def _progress_bar(label: str, unit: str = "frames"):
    """A terminal progress bar on stderr (drawn only when stderr is a terminal)."""
    def progress(done: int, total: int) -> None:
        if sys.stderr.isatty():
            width = 30
            filled = int(width * done / total)
            print(f"\r{label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {unit}",
                  end="" if done < total else "\n", file=sys.stderr)

    return progress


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

    table = localize(stack, pixel_size_nm=pixel_size_nm, progress=_progress_bar("localize"), **options)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, table.to_csv(index=False))
    n_frames = table["frame"].nunique() if len(table) else 0
    flagged = int((table["status"] != "converged").sum()) if len(table) else 0
    print(f"wrote {out}: {len(table)} fits in {n_frames} frames ({flagged} not converged or flagged)")
    return 0


def _rectangle(text: str) -> tuple[float, float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise InputError(f"ROI {text!r}: write X0,Y0,X1,Y1 in pixels of the first frame, e.g. 100,50,400,300")
    return values


def _phase(text: str):
    if text == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise InputError(f"--phase {text!r}: give auto or a frame index 0, 1, ...") from None


#: analyze options that a --params file may set, by their Python names
_ANALYZE_OPTIONS = {
    "frames_per_position": "--frames-per-position", "phase": "--phase", "device_roi": "--device-roi",
    "reference_rois": "--reference-roi", "max_link_distance_nm": "--max-link-distance", "first_n": "--first-n",
    "pixel_size_uncertainty_nm": "--pixel-size-uncertainty",
}
_LOCALIZE_FLAGS = {
    "k": "--k", "min_area": "--min-area", "estimator": "--estimator", "psf": "--psf",
    "camera_offset_adu": "--camera-offset", "camera_gain_adu_per_photon": "--camera-gain", "channel": "--channel",
    "frames": "--frames", "margin_px": "--margin", "exclude_edge": "--exclude-edge",
    "absolute_threshold": "--absolute-threshold",
}


def _given(flag: str, argv: Sequence[str]) -> bool:
    return any(token == flag or token.startswith(flag + "=") for token in argv)


def _analyze_options(args: argparse.Namespace, argv: Sequence[str]) -> dict:
    options = {
        **_localize_options(args),
        "frames_per_position": args.frames_per_position,
        "phase": _phase(args.phase),
        "device_roi": _rectangle(args.device_roi) if args.device_roi else None,
        "reference_rois": tuple(_rectangle(r) for r in args.reference_roi or ()),
        "max_link_distance_nm": args.max_link_distance,
        "first_n": args.first_n,
        "pixel_size_uncertainty_nm": args.pixel_size_uncertainty,
    }
    if args.params is None:
        return options
    from .analyze import read_parameter_file

    loaded = read_parameter_file(args.params)
    flags = {**_ANALYZE_OPTIONS, **_LOCALIZE_FLAGS}
    if loaded.get("pixel_size_nm") and args.pixel_size is None:  # the session's pitch, unless --pixel-size
        args.pixel_size = float(loaded["pixel_size_nm"])
    for name, value in loaded.items():
        if name in flags and not _given(flags[name], argv):
            options[name] = value
    return options


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .analyze import analyze, check_output_folder, file_sha256
    from .io import open_stack

    out = check_output_folder(args.out, args.force)  # before the work, not after
    options = _analyze_options(args, args.argv)
    stack, metadata_pixel_nm = open_stack(args.stack)
    pixel_size_nm = args.pixel_size if args.pixel_size is not None else metadata_pixel_nm
    if pixel_size_nm is None:
        raise InputError(f"{args.stack} has no pixel size in its metadata; give it with --pixel-size NM")
    result = analyze(stack, pixel_size_nm=pixel_size_nm, source=str(args.stack),
                     source_sha256=file_sha256(args.stack), progress=_progress_bar("analyze"), **options)
    result.save(out, force=args.force, figures=not args.no_figures)
    summary = result.summary
    for message in result.messages:
        print(f"note: {message}", file=sys.stderr)
    print(f"wrote {out}: {summary['n_frames']} frames, {summary['n_device_particles']} device and "
          f"{summary['n_reference_particles']} reference particles, {summary['n_steps']} steps of "
          f"{summary['step_mean_nm']:.2f} ± {summary['step_sd_nm']:.2f} nm; displacement uncertainty "
          f"{summary['displacement_uncertainty_nm']:.2f} nm (precision limit {summary['displacement_precision_nm']:.2f} nm)")
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from .batch import BATCH_SUMMARY, batch

    options = _analyze_options(args, args.argv)
    table = batch(args.stacks, args.out, scheduler=args.scheduler, workers=args.workers,
                  pixel_size_nm=args.pixel_size, force=args.force, progress=_progress_bar("batch", "stacks"),
                  **options)
    counts = table["status"].value_counts()
    for row in table[table["status"] == "failed"].itertuples():
        print(f"failed: {row.input}: {row.error}", file=sys.stderr)
    print(f"wrote {Path(args.out) / BATCH_SUMMARY}: {counts.get('done', 0)} analysed, {counts.get('skipped', 0)} "
          f"current and skipped, {counts.get('failed', 0)} failed")
    return 0 if not counts.get("failed", 0) else EXIT_USAGE  # the contract's status for unreadable input


def _cmd_compare(args: argparse.Namespace) -> int:
    import pandas as pd

    from .analysis import compare_devices

    if args.first_n is not None and args.first_n < 1:
        raise InputError(f"--first-n {args.first_n}: give 1 or more steps")
    tables = []
    for folder in (args.a, args.b):
        path = Path(folder) / "steps.csv"
        if not path.is_file():
            raise InputError(f"{folder} holds no steps.csv; give two folders written by 'analyze'")
        try:
            table = pd.read_csv(path)
        except (pd.errors.EmptyDataError, pd.errors.ParserError) as error:
            raise InputError(f"{path}: not a steps table ({error}); give folders written by 'analyze'") from None
        if not {"kind", "distance_nm"} <= set(table.columns):
            raise InputError(f"{path} lacks the kind and distance_nm columns; give folders written by 'analyze'")
        tables.append(table)
    result = compare_devices(*tables, first_n=args.first_n)
    print(json.dumps(result, indent=2))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(out=args.out, force=args.force, stream=sys.stdout)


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


def _add_analyze_options(sub: argparse.ArgumentParser) -> None:
    """The options the contract gives analyze and batch."""
    sub.add_argument("--frames-per-position", type=int, default=2, metavar="N")
    sub.add_argument("--phase", default="auto", help="auto, or the index of the first frame of the first position")
    sub.add_argument("--device-roi", metavar="X0,Y0,X1,Y1", help="rectangle holding the device (first frame, px)")
    sub.add_argument("--reference-roi", action="append", metavar="X0,Y0,X1,Y1",
                     help="rectangle holding stationary reference particles (repeatable)")
    sub.add_argument("--max-link-distance", type=float, default=500.0, metavar="NM")
    sub.add_argument("--first-n", type=int, default=100, metavar="N", help="also report step statistics of the first N steps")
    sub.add_argument("--params", type=Path, metavar="FILE", help="JSON parameters (flags on the command line win)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        allow_abbrev=False,  # --params must know which flags were given
        prog="napari-mems-kin",
        description="MEMS kinematics by super-resolution fluorescence microscopy (headless).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.add_parser = functools.partial(commands.add_parser, allow_abbrev=False)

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

    ana = commands.add_parser("analyze", help="the whole measurement: localize, register, steps, uncertainties")
    ana.add_argument("stack", type=Path, help="a TIFF or OME-TIFF stack")
    ana.add_argument("--out", required=True, type=Path, metavar="DIR")
    _add_localize_options(ana)
    _add_analyze_options(ana)
    ana.add_argument("--no-figures", action="store_true", help="skip the figures")
    ana.add_argument("--force", action="store_true", help="write into a folder that already holds results")
    ana.set_defaults(run=_cmd_analyze)

    cmp = commands.add_parser("compare", help="compare two devices' steps (folders written by analyze)")
    cmp.add_argument("a", type=Path, metavar="DIR_A")
    cmp.add_argument("b", type=Path, metavar="DIR_B")
    cmp.add_argument("--first-n", type=int, default=None, metavar="N", help="compare the first N steps of each")
    cmp.set_defaults(run=_cmd_compare)

    bat = commands.add_parser("batch", help="analyze many stacks on a dask cluster, one sub-folder each")
    bat.add_argument("stacks", nargs="+", type=Path, metavar="STACK")
    bat.add_argument("--out", required=True, type=Path, metavar="DIR")
    bat.add_argument("--scheduler", metavar="ADDRESS", help="a running dask scheduler, e.g. tcp://10.0.0.5:8786")
    bat.add_argument("--workers", type=int, default=2, metavar="N", help="local cluster processes (default 2)")
    _add_localize_options(bat)
    _add_analyze_options(bat)
    bat.add_argument("--force", action="store_true", help="re-analyze current results and replace others")
    bat.set_defaults(run=_cmd_batch)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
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
