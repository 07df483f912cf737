"""Write a result's files in a process of its own, so that the process showing it keeps drawing.

A result's figures are drawn by matplotlib, which is Python through and through: in a thread of the
GUI's process it holds the interpreter's lock most of the time, and the GUI, which needs the lock
for every repaint and click, is slowed to half its rate with gaps of up to 0.2 s (measured on 2048²
frames while the canvas repainted: longest gap 0.05-0.21 s in a thread, 0.012-0.015 s in a process
of its own, where the GUI idles at 0.012 s). The child process costs about two seconds of imports
before it writes; the caller waits for it in a worker thread, without the lock.

The result goes to the child as a pickle in a private temporary file (mode 0600, removed by the
child once read), and the child's answer comes back the same way. The child is ``python -P -m
napari_mems_kin.results.apart``: neither the running program's main module (as
``multiprocessing``'s spawn would import it, running a user's script a second time) nor a module in
the working folder is imported. Where no child can take the job (a bundled application, an
interpreter that does not start or cannot import this package), it is done in this process.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

from ..errors import InputError

__all__ = ["report_apart", "save_apart"]


def save_apart(result, folder: str | Path, force: bool = False, figures: bool = True, report: bool = False) -> Path:
    """:meth:`~napari_mems_kin.results.result.Result.save` in a child process.

    Parameters
    ----------
    result : Result
        The result to write.
    folder : str or Path
        The output folder.
    force, figures, report : bool
        As for ``Result.save``.

    Returns
    -------
    Path
        The folder written.

    Raises
    ------
    InputError
        The save's own refusals (a folder holding results without ``force``, a file, a lock held),
        as the save would raise them here.
    RuntimeError
        If the child failed once it had the job (its last line of stderr said why).
    """
    return _apart("save", result, Path(folder), force, figures, report)


def report_apart(result, folder: str | Path, force: bool = False) -> Path:
    """:func:`~napari_mems_kin.results.report.write_report` in a child process; the path of
    ``report.html``. Raises as :func:`save_apart`."""
    return _apart("report", result, Path(folder), force, False, True)


def _here(action: str, result, folder: Path, force: bool, figures: bool, report: bool) -> Path:
    """The job in this process: where no child can run it."""
    if action == "report":
        from .report import write_report

        return write_report(result, folder, force=force)
    return result.save(folder, force=force, figures=figures, report=report)


def _private_file(suffix: str) -> Path:
    handle, name = tempfile.mkstemp(prefix="napari_mems_kin_", suffix=suffix)  # 0600, never a link followed
    os.close(handle)
    return Path(name)


def _child_environment() -> dict:
    """The child's environment: this package's folder on its path only if a plain interpreter would
    not find it there (a source checkout run with PYTHONPATH), never ahead of what it already has."""
    import site

    package_root = str(Path(__file__).resolve().parents[2])
    known = {str(Path(p).resolve()) for p in [*site.getsitepackages(), site.getusersitepackages()]}
    env = dict(os.environ)
    if package_root not in known:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, (os.environ.get("PYTHONPATH"), package_root)))
    return env


def _apart(action: str, result, folder: Path, force: bool, figures: bool, report: bool) -> Path:
    if getattr(sys, "frozen", False) or not sys.executable:  # a bundled app: no interpreter to start
        return _here(action, result, folder, force, figures, report)
    job, answer = _private_file(".job"), _private_file(".answer")
    try:
        with open(job, "wb") as handle:
            pickle.dump((action, result, str(folder), force, figures, report, str(answer)), handle)
        try:
            # -P: the working folder is not put on the child's path (a random.py there would run)
            done = subprocess.run(
                [sys.executable, "-P", "-m", "napari_mems_kin.results.apart", str(job)],
                env=_child_environment(),
                capture_output=True,
                text=True,
                check=False,
            )
        except OSError:  # the interpreter cannot be started
            return _here(action, result, folder, force, figures, report)
        if job.exists():  # the child never took the job (it could not import us): done here instead
            return _here(action, result, folder, force, figures, report)
        try:
            with open(answer, "rb") as handle:
                kind, *payload = pickle.load(handle)
        except (OSError, EOFError, pickle.UnpicklingError):
            kind, payload = None, ()
        if kind == "written":
            return Path(payload[0])
        if kind == "refused":
            raise InputError(*payload)
        last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        raise RuntimeError(f"writing the result in a child process failed: {last}")
    finally:
        job.unlink(missing_ok=True)
        answer.unlink(missing_ok=True)


def _child(job_path: str) -> int:
    with open(job_path, "rb") as handle:
        action, result, folder, force, figures, report, answer = pickle.load(handle)
    Path(job_path).unlink(missing_ok=True)  # taken: the result's pickle does not outlive the job
    try:
        written = _here(action, result, Path(folder), force, figures, report)
        reply = ("written", str(written))
    except InputError as error:
        reply = ("refused", error.template, error._parameter)
    except OSError as error:
        where = f"{error.filename}: " if error.filename else ""
        reply = ("refused", f"{where}{error.strerror or error}", None)
    with open(answer, "wb") as handle:
        pickle.dump(reply, handle)
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1]))
