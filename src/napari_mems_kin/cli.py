"""The ``napari-mems-kin`` command line (see the project's interface contract).

Every user mistake ends as one line on stderr and exit status 2; nothing here prints a
traceback for a bad flag, a bad value or an unreadable file.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

#: Ctrl-Cs that came while the command line started (its imports, before :func:`main` takes Ctrl-C
#: over): noted here and taken by :func:`main` as any other, since a KeyboardInterrupt raised inside
#: an import can leave the import half done. Only when run as the command (not when imported).
_STARTUP_SIGINT: list = []
if __name__ == "__main__" or Path(sys.argv[0] if sys.argv else "").name == "napari-mems-kin":
    signal.signal(signal.SIGINT, lambda signum, frame: _STARTUP_SIGINT.append(signum))

# (the imports below come after the start-up handler: they are most of the start-up)
from . import __version__  # noqa: E402
from .config.parameters import GROUPS, LOCALIZE_GROUPS, Parameters, flag_words, read_parameter_file, spec_of  # noqa: E402
from .config.spec import jsonable  # noqa: E402
from .errors import InputError, worded  # noqa: E402
from .io.stacks import resolve_pixel_size  # noqa: E402
from .io.transactions import check_output_folder, output_lock, output_path  # noqa: E402

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are a single line and exit status 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse's API
        raise InputError(f"{message} (see '{self.prog} --help')")


def _out_argument(text: str) -> Path:
    """An argparse ``type`` for ``--out``: refuses an empty path (``Path("")`` would be ``.``)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("--out is empty; give the path to write to")
    return Path(text)


def _nm_argument(text: str, allow_zero: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a {'non-negative' if allow_zero else 'positive'} number of nm"
        )
    return value


def _positive_float(text: str) -> float:
    """An argparse ``type``: a finite number above 0."""
    return _nm_argument(text, allow_zero=False)


def _non_negative_float(text: str) -> float:
    """An argparse ``type``: a finite number of at least 0."""
    return _nm_argument(text, allow_zero=True)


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
    from .simulation.parameters import simulation_parameters
    from .simulation.render import stack_shape
    from .simulation.simulator import SIMULATION_FILES, simulate_truth, write_simulation

    params = simulation_parameters(args.preset, **_simulation_overrides(args))
    out = check_output_folder(args.out, SIMULATION_FILES, args.force)
    with output_lock(out):  # a concurrent run on the same --out is refused now, not after the work
        check_output_folder(out, SIMULATION_FILES, args.force)
        truth = simulate_truth(params)
        write_simulation(truth, out, force=args.force)
    shape = "x".join(str(v) for v in stack_shape(truth))
    print(
        f"wrote {out / 'stack.ome.tif'} ({shape}, pixel {params.pixel_size_nm:g} nm) and the truth "
        f"tables truth_poses.csv, truth_steps.csv, truth_particles.csv in {out}"
    )
    return 0


def _flag_type(name: str):
    """An argparse ``type`` that reads and checks one value of the parameter ``name``."""
    spec = spec_of(name)

    def convert(text: str):
        try:
            if spec.kind == "fits":  # one fit per flag
                fits = spec.from_text(name, text)
                if len(fits) != 1:
                    raise InputError(
                        f"{name} = {text!r}: expected one fit FRAME,ROI_X0,ROI_Y0,ROI_X1,ROI_Y1 per "
                        f"{spec.flag} (repeat the flag for more)"
                    )
                return fits[0]
            if spec.kind == "regions":  # one region per flag
                return dataclasses.replace(spec, kind="region").from_text(name, text)
            if spec.kind in ("bodies", "pairs"):  # one per flag
                values = spec.from_text(name, text)
                if len(values) != 1:
                    raise InputError(f"{name} = {text!r}: expected one per {spec.flag} (repeat the flag for more)")
                return values[0]
            return spec.from_text(name, text)
        except InputError as error:
            raise argparse.ArgumentTypeError(error.worded(flag_words)) from None

    convert.__name__ = name
    return convert


def _add_parameter_flags(sub: argparse.ArgumentParser, groups: tuple[str, ...]) -> None:
    """One flag per field of the parameter model in ``groups`` (its unit, range and default in the
    help), and ``--params FILE``.

    Flags left out of the command line are absent from the parsed namespace (``SUPPRESS``), so
    a ``--params`` file's values win over the defaults and the flags given win over the file.
    """
    for f in dataclasses.fields(Parameters):
        spec = f.metadata["spec"]
        if spec.group not in groups:
            continue
        default = spec.to_text(f.default) if f.default not in ((), None) else "none"
        extra = "; ".join(p for p in (spec.range_text(), f"default {default}") if p)
        options = dict(dest=f.name, default=argparse.SUPPRESS, help=f"{worded(spec.help, flag_words)} [{extra}]")
        if spec.kind == "bool":
            sub.add_argument(spec.flag, action=argparse.BooleanOptionalAction, **options)
            continue
        metavar = {
            "region": "X0,Y0,X1,Y1",
            "regions": "X0,Y0,X1,Y1",
            "bodies": "NAME=X0,Y0,X1,Y1",
            "name": "NAME",
            "path": "FILE",
            "pairs": "A:B",
            "fits": "FRAME,X0,Y0,X1,Y1",
            "frames": "FIRST:LAST",
            "phase": "{auto,0,1,...}",
            "int": "N",
        }.get(spec.kind, spec.unit.upper() or "VALUE")
        if spec.kind == "choice":
            metavar = "{" + ",".join(str(c) for c in spec.choices) + "}"
        action = "append" if spec.kind in ("regions", "fits", "bodies", "pairs") else "store"
        sub.add_argument(
            spec.flag, type=_flag_type(f.name), action=action, metavar=metavar.replace("/", "_"), **options
        )
    sub.add_argument(
        "--params",
        type=Path,
        metavar="FILE",
        help="JSON parameters, as the GUI saves them or a summary.json (flags given here win)",
    )


def _parameters(
    args: argparse.Namespace, groups: tuple[str, ...], metadata_pixel_nm: float | None = None, source: str = ""
) -> Parameters:
    """The parameters of a command: defaults, then the ``--params`` file, then the flags given."""
    values: dict = {}
    if getattr(args, "params", None) is not None:
        values.update(read_parameter_file(args.params))
        if set(values) - set(Parameters.names(groups)):
            values = {k: v for k, v in values.items() if k in Parameters.names(groups)}
    given = {name: getattr(args, name) for name in Parameters.names(groups) if hasattr(args, name)}
    values.update(given)
    if values.get("calibration") and "pixel_size_uncertainty_nm" in given:
        raise InputError(
            "{pixel_size_uncertainty_nm} and {calibration}: the calibration measures the pixel size's uncertainty; "
            "give one of the two"
        )
    if isinstance(values.get("calibration"), str) and values["calibration"].strip():
        values["calibration"] = os.path.abspath(values["calibration"])  # the summary names the file wherever it is read
    from_calibration = values.get("calibration") and values.get("pixel_size_nm") is None and metadata_pixel_nm is None
    if (metadata_pixel_nm is not None or source) and not from_calibration:
        values["pixel_size_nm"] = resolve_pixel_size(source, values.get("pixel_size_nm"), metadata_pixel_nm)
    return Parameters.from_mapping(values, groups)


def _options(params: Parameters, groups: tuple[str, ...]) -> dict:
    """The keyword options of the API for ``params``: every field of ``groups`` but the pixel size."""
    return {name: getattr(params, name) for name in params.names(groups) if name != "pixel_size_nm"}


#: what ``analyze`` does after its frames are fitted, as its status line says
KINEMATICS_STATUS = "tracks, bodies, poses, steps and their uncertainties"


def _progress_bar(label: str, unit: str = "frames", then: str | None = None):
    """A terminal progress bar on stderr (drawn only when stderr is a terminal), and the
    :func:`_status` line ``then`` once it is full (what the run does next, which has no bar)."""

    def progress(done: int, total: int) -> None:
        if sys.stderr.isatty():
            width = 30
            filled = int(width * done / total)
            print(
                f"\r{label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {unit}",
                end="" if done < total else "\n",
                file=sys.stderr,
            )
        if done >= total and then is not None:
            _status(f"{label}: {then}")

    return progress


def _status(text: str) -> None:
    """One line on stderr saying what a long run is doing, on a terminal only (a pipe or a log
    file gets only the results and the notes)."""
    if sys.stderr.isatty():
        print(f"{text} ...", file=sys.stderr, flush=True)


def _refuse_existing(out: Path, force: bool) -> None:
    if out.exists() and not force:
        raise InputError(f"{out} already exists; choose another --out file or pass --force to replace it")


def _output_file(args: argparse.Namespace, suffix: str) -> Path:
    """``--out`` of a command that writes one file: checked as an output beside ``args.stack``,
    refused if it exists (without ``--force``) or is a folder. Check it again under its lock."""
    out = output_path(args.out, inputs=[args.stack], kind="file")
    _refuse_existing(out, args.force)
    if out.is_dir():
        raise InputError(f"{out} is a folder; give a {suffix} file for --out")
    return out


def _cmd_localize(args: argparse.Namespace) -> int:
    from .io.stacks import open_stack
    from .io.transactions import atomic_write_text
    from .localization.localizer import localize_stack

    out = _output_file(args, ".csv")
    _parameters(args, LOCALIZE_GROUPS)  # bad values are refused before the stack is opened
    with output_lock(out):  # as analyze's folders: a second run on this file is refused at once
        _refuse_existing(out, args.force)  # under the lock: check and write do not race
        stack, metadata_pixel_nm = open_stack(args.stack)
        params = _parameters(args, LOCALIZE_GROUPS, metadata_pixel_nm, str(args.stack))
        table = localize_stack(stack, params, progress=_progress_bar("localize"))
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, table.to_csv(index=False))
    n_frames = table["frame"].nunique() if len(table) else 0
    flagged = int((table["status"] != "converged").sum()) if len(table) else 0
    if not params.calibrated:
        from .pipeline import UNCALIBRATED

        print(f"warning: {UNCALIBRATED}", file=sys.stderr)
    print(f"wrote {out}: {len(table)} fits in {n_frames} frames ({flagged} not converged or flagged)")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibration.lattice import calibration_record, fit_grid, residuals_figure_path
    from .io.files import file_sha256
    from .io.stacks import open_stack
    from .io.transactions import atomic_write_bytes, atomic_write_text
    from .localization.localizer import as_frames, localize_stack
    from .results.figures import grid_residuals_png

    out = _output_file(args, ".json")
    figure = residuals_figure_path(out)
    _refuse_existing(figure, args.force)
    params = _parameters(args, LOCALIZE_GROUPS)  # before the stack is opened; the pixel size is not asked for
    with output_lock(out):
        for written in (out, figure):  # under the lock: check and write do not race
            _refuse_existing(written, args.force)
        stack, metadata_pixel_nm = open_stack(args.stack)
        nominal_nm = params.pixel_size_nm if params.pixel_size_nm is not None else metadata_pixel_nm
        table = localize_stack(stack, params, progress=_progress_bar("calibrate", then="the lattice"))
        frame_shape = tuple(as_frames(stack, params.channel).shape[1:])
        fit = fit_grid(
            table,
            args.pitch_nm,
            frame_shape,
            lattice=args.lattice,
            pitch_uncertainty_nm=args.pitch_uncertainty_nm,
            nominal_pixel_size_nm=nominal_nm,  # --pixel-size or the metadata's: a check only
        )
        record = calibration_record(fit, str(args.stack), file_sha256(args.stack), frame_shape)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(figure, grid_residuals_png(fit))
        atomic_write_text(out, json.dumps(record, indent=2) + "\n")
    x_rms, y_rms = fit.residual_rms_nm
    axes = f"x {fit.pixel_size_x_nm:.4f}, y {fit.pixel_size_y_nm:.4f} nm, " if fit.anisotropic else ""
    print(
        f"wrote {out}: pixel size {fit.pixel_size_nm:.4f} ± {fit.pixel_size_uncertainty_nm:.4f} nm ({axes}"
        f"distortion {fit.model}) from {fit.n_points} points of a {fit.lattice} grid in {fit.n_frames} frames; "
        f"residual RMS {x_rms:.2f}, {y_rms:.2f} nm; residual vectors in {figure.name}"
    )
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .io.files import file_sha256
    from .io.stacks import open_stack
    from .io.tables import is_localization_table, read_localization_table
    from .pipeline import analyze_localization_table, analyze_stack
    from .results.result import REFUSED_FILES

    out = check_output_folder(args.out, REFUSED_FILES, args.force, inputs=[args.stack])  # before the work
    given = _parameters(args, GROUPS)  # bad values are refused before the stack is opened
    with output_lock(out):  # held to the end: a second run on this --out is refused at once
        check_output_folder(out, REFUSED_FILES, args.force)  # under the lock: check and write do not race
        if is_localization_table(args.stack):  # a ThunderSTORM CSV or a Picasso HDF5: no localization here
            table = read_localization_table(args.stack, pixel_size_nm=given.pixel_size_nm)  # --pixel-size wins
            params = _parameters(args, GROUPS, table.pixel_size_nm, str(args.stack))
            _status(f"analyze: {KINEMATICS_STATUS} of {len(table.table)} localizations")
            result = analyze_localization_table(table, params)
        else:
            stack, metadata_pixel_nm = open_stack(args.stack)
            params = _parameters(args, GROUPS, metadata_pixel_nm, str(args.stack))
            result = analyze_stack(
                stack,
                params,
                source=str(args.stack),
                source_sha256=file_sha256(args.stack),
                progress=_progress_bar("analyze", then=KINEMATICS_STATUS),
            )
        _status(f"analyze: writing {out}")
        result.save(out, force=args.force, figures=not args.no_figures, report=args.report)
    _print_result(out, result)
    return 0


def _print_result(out: Path, result) -> None:
    """What ``analyze`` (and ``watch``) print once the result is saved: its notes on stderr, one
    line of what was measured on stdout."""
    summary = result.summary
    for message in result.messages:
        print(
            f"{'warning' if message.startswith('uncalibrated') else 'note'}: {worded(message, flag_words)}",
            file=sys.stderr,
        )
    if result.stage is not None:
        per_min = summary.get("stage_drift_nm_per_min")
        rate = f" = {per_min:.2f} nm/min" if per_min is not None and math.isfinite(per_min) else ""
        print(
            f"wrote {out}: stability, {summary['n_frames']} frames, {summary['n_stage_particles']} stage particles: "
            f"drift {summary['stage_drift_nm_per_frame']:.3f} ± {summary['stage_drift_se_nm_per_frame']:.3f} nm/frame"
            f"{rate} (net {summary['stage_net_drift_nm']:.1f} nm), jitter {summary['stage_jitter_nm']:.2f} nm 2-D "
            f"(precision {summary['stage_precision_nm']:.2f} nm)"
        )
        return
    print(
        f"wrote {out}: {summary['n_frames']} frames, {summary['n_device_particles']} device and "
        f"{summary['n_reference_particles']} reference particles, {summary['n_steps']} steps: mean "
        f"{summary['step_mean_nm']:.2f} nm (standard uncertainty {summary['step_mean_combined_uncertainty_nm']:.2f} "
        f"nm), SD {summary['step_sd_nm']:.2f} nm; step error {summary['displacement_uncertainty_nm']:.2f} nm 2-D "
        f"(precision limit {summary['displacement_precision_nm']:.2f} nm)"
    )


def _cmd_watch(args: argparse.Namespace) -> int:
    from .io.growing import frame_source
    from .results.result import REFUSED_FILES
    from .watch import LiveAnalysis, status_line

    source = frame_source(args.path)  # a missing path is refused before anything else
    out = check_output_folder(args.out, REFUSED_FILES, args.force, inputs=[args.path])
    params = _parameters(args, GROUPS)  # bad values are refused before the first frame is read
    for flag, value, most in (("--poll", args.poll, 3600), ("--idle-timeout", args.idle_timeout, 86400)):
        if not 0 < value <= most:
            raise InputError(f"{flag} {value:g}: expected seconds, 0 < value <= {most}")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames}: expected a whole number of frames >= 1")
    with output_lock(out):  # held to the end: a second run on this --out is refused at once
        check_output_folder(out, REFUSED_FILES, args.force)
        live = LiveAnalysis(source, params=params)
        print(
            f"following {source.name} (poll {args.poll:g} s; ends after {args.idle_timeout:g} s without a new "
            "frame, or Ctrl-C)",
            flush=True,
        )
        while True:
            why = live.follow(
                poll_s=args.poll,
                idle_timeout_s=args.idle_timeout,
                max_frames=args.max_frames,
                update_interval_s=1.0,
                on_update=lambda lv, r: print(status_line(lv, r), flush=True),
            )
            if why != "changed" or not args.restart_on_replace:
                break
            print(f"{live.changed}: starting over from its first frame (--restart-on-replace)", flush=True)
            live = LiveAnalysis(frame_source(args.path), params=params)
        ended = {
            "idle": f"no new frame for {args.idle_timeout:g} s",
            "max_frames": f"{args.max_frames} frames read",
            "complete": "the last frame of --frames read",
            "interrupted": "interrupted (Ctrl-C)",
            "stopped": "stopped",
            "changed": str(live.changed),
        }[why]
        print(f"stopped following: {ended}; analysing the {live.n_frames} frames localized", flush=True)
        result = live.finish()  # after a Ctrl-C too: what was analysed is saved (a second one ends at once)
        result.save(out, force=args.force, figures=not args.no_figures, report=args.report)
    _print_result(out, result)
    latency = live.latency_s()
    print(
        f"latency from a frame readable to its pose known: median {latency['median']:.3f} s, max "
        f"{latency['max']:.3f} s over {latency['n']} frames"
    )
    if why == "interrupted":  # main() adds the one line "napari-mems-kin: interrupted" on stderr
        print(f"interrupted: saved the {live.n_frames} frames analysed before Ctrl-C in {out}")
        return EXIT_INTERRUPTED
    if why == "changed":
        raise InputError(
            f"{live.changed}: the {live.n_frames} frames read before are saved as partial in {out}; give "
            "--restart-on-replace to start over from the new file's first frame instead"
        )
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from .batch import BATCH_SUMMARY, batch

    params = _parameters(args, GROUPS)
    table = batch(
        args.stacks,
        args.out,
        scheduler=args.scheduler,
        workers=args.workers,
        pixel_size_nm=params.pixel_size_nm,
        force=args.force,
        progress=_progress_bar("batch", "stacks"),
        **_options(params, GROUPS),
    )
    counts = table["status"].value_counts()
    for row in table[table["status"] == "failed"].itertuples():
        print(f"failed: {row.input}: {row.error}", file=sys.stderr)
    print(
        f"wrote {Path(args.out) / BATCH_SUMMARY}: {counts.get('done', 0)} analysed, {counts.get('skipped', 0)} "
        f"current and skipped, {counts.get('failed', 0)} failed"
    )
    return 0 if not counts.get("failed", 0) else EXIT_USAGE  # the contract's status for unreadable input


def _cmd_compare(args: argparse.Namespace) -> int:
    from .kinematics.compare import compare_devices
    from .results.result import read_steps_table

    fix = "give two folders written by 'analyze'"
    tables = [read_steps_table(Path(folder), fix=fix) for folder in (args.a, args.b)]
    result = compare_devices(*tables, first_n=args.first_n)
    print(json.dumps(jsonable(result), indent=2))
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from .plan import Design, plan_design, plan_run

    targets = {
        "target_step_se_nm": args.target_step_se_nm,
        "target_curvature_se_rad_per_mm": args.target_curvature_se_rad_per_mm,
    }
    given = {name: getattr(args, name) for name in _design_fields() if getattr(args, name) is not None}
    if args.folder is not None:
        if given:
            raise InputError(
                f"plan: give a measured run (DIR) or a described design (--{next(iter(given)).replace('_', '-')} ...), "
                "not both"
            )
        result = plan_run(args.folder, **targets)
    else:
        result = plan_design(Design.from_mapping(given), **targets)
    print(json.dumps(jsonable(result), indent=2))
    return 0


def _design_fields() -> dict[str, tuple[type, object, str]]:
    """The design's fields as ``plan`` flags: name -> (type, default, help)."""
    from dataclasses import fields

    from .plan import Design

    helps = {
        "n_particles": "fluorescent particles on the device",
        "photons": "detected photons per particle and frame (geometric mean)",
        "photon_ratio": "brightest over dimmest particle",
        "constellation_rms_radius_nm": "RMS distance of the particles from their centroid, nm",
        "background_photons": "background photons per pixel and frame",
        "pixel_size_nm": "pixel pitch in the object plane, nm",
        "sigma_nm": "the PSF's Gaussian sigma, nm",
        "jitter_nm": "the stage's jitter per axis and frame, nm",
        "rotation_jitter_urad": "the stage's (or device's) rotation jitter per frame, urad",
        "n_reference": "reference particles on the substrate",
        "reference_photons": "their photons per frame (default: as the device's)",
        "frames_per_position": "frames at each position",
        "step_nm": "the actuator's mean step, nm",
        "step_sd_nm": "its SD, nm",
        "step_autocorrelation": "its lag-1 autocorrelation",
        "rotation_walk_urad": "SD of the orientation's random walk per step, urad",
    }
    out = {}
    for field in fields(Design):
        kind = int if field.type == "int" else float  # the annotation's text (annotations are postponed)
        out[field.name] = (kind, field.default, helps[field.name])
    return out


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(out=args.out, force=args.force, stream=sys.stdout)


def _number(kind: type, name: str):
    """An argparse type: a finite ``kind`` or one line saying what is wrong with the value."""

    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"--{name.replace('_', '-')} {text!r} is not {'an integer' if kind is int else 'a number'}"
            ) from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"--{name.replace('_', '-')} {text!r} is not finite")
        return value

    return convert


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
    sim.add_argument("--out", required=True, type=_out_argument, metavar="DIR")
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
    sim.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="any other simulation parameter, e.g. --set read_noise_e=2 (repeatable)",
    )
    sim.add_argument("--force", action="store_true", help="replace the files of an earlier simulation in DIR")
    sim.set_defaults(run=_cmd_simulate)

    demo = commands.add_parser("demo", help="simulate a small paper-like experiment and report it")
    demo.add_argument(
        "--out",
        type=_out_argument,
        metavar="DIR",
        default=None,
        help="keep the simulated files and results here (default: a temporary folder)",
    )
    demo.add_argument("--force", action="store_true", help="replace earlier results in DIR")
    demo.set_defaults(run=_cmd_demo)

    loc = commands.add_parser("localize", help="Steps 1-3 of the method on every frame: the localization table")
    loc.add_argument("stack", type=Path, help="a TIFF or OME-TIFF stack")
    loc.add_argument("--out", required=True, type=_out_argument, metavar="FILE.csv")
    _add_parameter_flags(loc, LOCALIZE_GROUPS)
    loc.add_argument("--force", action="store_true", help="replace FILE.csv if it exists")
    loc.set_defaults(run=_cmd_localize)

    ana = commands.add_parser(
        "analyze",
        help="the whole measurement: localize, register, steps, uncertainties "
        "(of a stack, or of a ThunderSTORM or Picasso localization table)",
    )
    ana.add_argument(
        "stack",
        type=Path,
        metavar="STACK|TABLE",
        help="a TIFF or OME-TIFF stack, or a localization table: a ThunderSTORM CSV (recognised by its "
        "header; give --pixel-size NM unless its -protocol.txt is beside it) or a Picasso "
        ".hdf5 with its .yaml beside it (pixel size from the YAML's Pixelsize; --pixel-size "
        "wins); a table is analysed from its localizations, the detection and fit options unused",
    )
    ana.add_argument("--out", required=True, type=_out_argument, metavar="DIR")
    _add_parameter_flags(ana, GROUPS)
    ana.add_argument("--no-figures", action="store_true", help="skip the figures")
    ana.add_argument(
        "--report",
        action="store_true",
        help="also write report.html: the summary, uncertainty budget, parameters and figures in one file",
    )
    ana.add_argument("--force", action="store_true", help="write into a folder that already holds results")
    ana.set_defaults(run=_cmd_analyze)

    wat = commands.add_parser("watch", help="follow an acquisition: a TIFF being written, or a folder receiving TIFFs")
    wat.add_argument(
        "path",
        type=Path,
        metavar="PATH",
        help="a TIFF to which pages are appended, or a folder receiving one TIFF per frame",
    )
    wat.add_argument("--out", required=True, type=_out_argument, metavar="DIR")
    _add_parameter_flags(wat, GROUPS)
    wat.add_argument("--poll", type=float, default=0.2, metavar="S", help="seconds between looks at PATH (default 0.2)")
    wat.add_argument(
        "--idle-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="stop following when no new frame arrives for this long, s (default 10)",
    )
    wat.add_argument(
        "--max-frames", type=int, default=None, metavar="N", help="stop after N frames (default: no limit)"
    )
    wat.add_argument(
        "--restart-on-replace",
        action="store_true",
        help="when PATH is replaced, cut short or rewritten, start over from its first frame "
        "(default: stop, save the frames read before as partial, exit 2)",
    )
    wat.add_argument("--no-figures", action="store_true", help="skip the figures")
    wat.add_argument("--report", action="store_true", help="also write report.html (as analyze --report)")
    wat.add_argument("--force", action="store_true", help="write into a folder that already holds results")
    wat.set_defaults(run=_cmd_watch)

    cal = commands.add_parser(
        "calibrate", help="the pixel size and distortion from a stack of a grid of known pitch: calib.json"
    )
    cal.add_argument("stack", type=Path, help="a TIFF or OME-TIFF stack of a still calibration grid")
    cal.add_argument("--pitch-nm", required=True, type=_positive_float, metavar="P", help="the grid's pitch (nm)")
    cal.add_argument(
        "--pitch-uncertainty-nm",
        type=_non_negative_float,
        default=0.0,
        metavar="U",
        help="the pitch's standard uncertainty (nm; Type B, from the grid's maker) [default 0]",
    )
    cal.add_argument("--lattice", choices=("auto", "square", "hexagonal"), default="auto")
    cal.add_argument("--out", required=True, type=_out_argument, metavar="FILE.json")
    _add_parameter_flags(cal, LOCALIZE_GROUPS)
    cal.add_argument("--force", action="store_true", help="replace FILE.json if it exists")
    cal.set_defaults(run=_cmd_calibrate)

    cmp = commands.add_parser("compare", help="compare two devices' steps (folders written by analyze)")
    cmp.add_argument("a", type=Path, metavar="DIR_A")
    cmp.add_argument("b", type=Path, metavar="DIR_B")
    cmp.add_argument(
        "--first-n",
        type=_flag_type("first_n"),
        default=None,
        metavar="N",
        help=f"compare the first N steps of each [{spec_of('first_n').range_text()}; default all]",
    )
    cmp.set_defaults(run=_cmd_compare)

    pla = commands.add_parser(
        "plan",
        help="the precision a design will reach (or a measured run reached) and the positions a target needs",
        description="Predict sigma_x, sigma_y, sigma_theta, the 2-D step uncertainty, the minimum detectable "
        "step and the positions needed for a target SE, from a described design (the flags below) or "
        "from a folder written by 'analyze' (DIR); prints JSON.",
    )
    pla.add_argument("folder", type=Path, nargs="?", default=None, metavar="DIR")
    for name, (kind, default, text) in _design_fields().items():
        shown = "as the device's" if default is None else f"{default:g}"
        pla.add_argument(
            "--" + name.replace("_", "-"), type=_number(kind, name), default=None, help=f"{text} [default {shown}]"
        )
    for name, text in (
        ("target_step_se_nm", "the standard error wanted of the mean step, nm"),
        ("target_curvature_se_rad_per_mm", "the standard error wanted of the curvature, rad/mm"),
    ):
        pla.add_argument("--" + name.replace("_", "-"), type=_number(float, name), default=None, help=text)
    pla.set_defaults(run=_cmd_plan)

    bat = commands.add_parser("batch", help="analyze many stacks on a dask cluster, one sub-folder each")
    bat.add_argument("stacks", nargs="+", type=Path, metavar="STACK")
    bat.add_argument("--out", required=True, type=_out_argument, metavar="DIR")
    bat.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running dask scheduler, e.g. tcp://10.0.0.5:8786 or tls://...; dask speaks "
        "pickle on the wire, which runs code: only connect to a scheduler you trust, and use "
        "TLS across machines",
    )
    bat.add_argument("--workers", type=int, default=2, metavar="N", help="local cluster processes (default 2)")
    _add_parameter_flags(bat, GROUPS)
    bat.add_argument("--force", action="store_true", help="re-analyze current results and replace others")
    bat.set_defaults(run=_cmd_batch)
    verbose = "also show the warnings and log messages of the libraries used (numpy, scipy, tifffile, dask ...)"
    parser.add_argument("--verbose", action="store_true", help=verbose)
    for sub in commands.choices.values():
        sub.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS, help=verbose)
    return parser


#: What ``str.splitlines`` breaks a line at, escaped in messages.
_LINE_BREAKS = {ord(c): c.encode("unicode_escape").decode() for c in "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"}


def _one_line(message: object) -> str:
    """``message`` on one line: a user's text quoted in it may hold line breaks."""
    return str(message).translate(_LINE_BREAKS)


def _interrupted_by(error: BaseException) -> bool:
    """Whether ``error`` is, or was caused by, a Ctrl-C (numba turns one into a SystemError)."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False


def _verbose(argv: Sequence[str] | None) -> bool:
    return "--verbose" in (sys.argv[1:] if argv is None else list(argv))


@contextlib.contextmanager
def _library_warnings(verbose: bool):
    """Library warnings (numpy, scipy, pandas, matplotlib, dask) and their log messages kept off
    stderr: the command's own lines say what matters. ``--verbose`` shows them."""
    import logging
    import warnings

    if verbose:
        handler = logging.StreamHandler(sys.stderr)
        handler.setLevel(logging.WARNING)
        handler.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: print(
                warnings.formatwarning(message, category, filename, lineno, line), end="", file=sys.stderr
            )
            logging.root.addHandler(handler)
            try:
                yield
            finally:
                logging.root.removeHandler(handler)
        return
    disabled = logging.root.manager.disable
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        logging.disable(logging.WARNING)
        try:
            yield
        finally:
            logging.disable(disabled)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status.

    Every outcome but success is one line on stderr: a user mistake (exit 2), or a Ctrl-C
    ("interrupted", exit 130; taken between batches of frames, see :mod:`.interrupt`).
    """
    from . import interrupt

    with interrupt.sigint_handler(), _library_warnings(_verbose(argv)):
        try:
            if _STARTUP_SIGINT:  # pressed while the command started
                raise KeyboardInterrupt
            code = _run(argv)
        except BaseException as error:
            if not (interrupt.received() or _interrupted_by(error)) or isinstance(error, SystemExit):
                raise
            code = None
        if code is None or interrupt.received():  # also a Ctrl-C some library caught and went on
            print("napari-mems-kin: interrupted", file=sys.stderr)
            if argv is None:  # the console script: end here, with this status
                _exit_now(EXIT_INTERRUPTED)
            return EXIT_INTERRUPTED
        return code


def _exit_now(code: int) -> None:
    """End the process with ``code`` once stdout and stderr are flushed.

    A KeyboardInterrupt that passed through code run by ``PyRun_String`` (some C extensions
    import that way) makes the interpreter kill itself with SIGINT at exit even though it was
    caught, which would end an interrupted command with -2 instead of 130. Every ``finally`` and
    context manager has run by now; only the interpreter's own clean-up is skipped.
    """
    import os

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


#: The module each command needs first, and with it the heavy libraries (numpy, pandas, scipy, numba)
_FIRST_MODULE = {command: "napari_mems_kin.pipeline" for command in ("analyze", "localize", "watch", "batch", "demo")}
_FIRST_MODULE["simulate"] = "napari_mems_kin.simulation.simulator"


def _load_libraries(command: str) -> None:
    """Import what ``command`` needs before it starts, with a Ctrl-C held back until the imports
    are done: a KeyboardInterrupt raised inside the import machinery can be swallowed by one of
    its callbacks ("Exception ignored") and leave a module lock held, so that the command hangs
    instead of ending."""
    import importlib

    from . import interrupt

    if command in _FIRST_MODULE:
        with interrupt.deferred():
            importlib.import_module(_FIRST_MODULE[command])


def _run(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        _load_libraries(args.command)
        return args.run(args)
    except InputError as error:
        print(f"napari-mems-kin: error: {_one_line(error.worded(flag_words))}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        where = f"{error.filename}: " if error.filename else ""
        print(
            _one_line(f"napari-mems-kin: error: {where}{error.strerror or error}; check the path and its permissions"),
            file=sys.stderr,
        )
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
