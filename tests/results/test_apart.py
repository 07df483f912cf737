"""A result written in a process of its own (the GUI's Export): the same files as ``Result.save``
and ``write_report``, the same refusals, nothing left in the temporary folder."""

import tempfile
from pathlib import Path

import pytest

from napari_mems_kin import analyze, simulate
from napari_mems_kin.errors import InputError
from napari_mems_kin.results.apart import report_apart, save_apart
from napari_mems_kin.results.report import write_report


@pytest.fixture(scope="module")
def result():
    stack, _ = simulate("small", n_positions=12, seed=2)
    return analyze(stack, pixel_size_nm=46.82)


def _ours(folder: Path) -> list[Path]:
    return sorted(folder.iterdir())


def test_the_files_written_apart_are_those_written_here(result, tmp_path):
    here, apart = tmp_path / "here", tmp_path / "apart"
    result.save(here)
    left_before = set(Path(tempfile.gettempdir()).glob("napari_mems_kin_*"))
    assert save_apart(result, apart) == apart
    assert [p.name for p in _ours(apart)] == [p.name for p in _ours(here)]
    for path in _ours(here):
        if path.suffix in (".csv", ".json"):
            assert (apart / path.name).read_bytes() == path.read_bytes(), path.name
        else:  # figures: PNGs of the same size
            assert abs((apart / path.name).stat().st_size - path.stat().st_size) < 0.05 * path.stat().st_size
    assert set(Path(tempfile.gettempdir()).glob("napari_mems_kin_*")) == left_before  # job and answer removed
    assert report_apart(result, apart) == apart / "report.html"
    write_report(result, here)
    assert len((apart / "report.html").read_text()) == pytest.approx(len((here / "report.html").read_text()), rel=0.05)


def test_a_refusal_apart_is_the_refusal_here(result, tmp_path):
    folder = tmp_path / "out"
    save_apart(result, folder)
    with pytest.raises(InputError) as here:
        result.save(folder)
    with pytest.raises(InputError) as apart:
        save_apart(result, folder)
    assert str(apart.value) == str(here.value) and apart.value.template == here.value.template
    report_apart(result, folder)
    with pytest.raises(InputError, match="report.html"):  # a second report only with force
        report_apart(result, folder)
    report_apart(result, folder, force=True)
    (tmp_path / "a_file").write_text("mine")
    with pytest.raises(InputError):
        save_apart(result, tmp_path / "a_file")
    assert (tmp_path / "a_file").read_text() == "mine"  # nothing a user made is touched


def test_a_working_folder_holding_a_stdlib_name_is_not_imported_by_the_child(result, tmp_path, monkeypatch):
    (tmp_path / "random.py").write_text("raise SystemExit('a random.py of the working folder ran')\n")
    monkeypatch.chdir(tmp_path)
    assert save_apart(result, tmp_path / "out") == tmp_path / "out"
    assert (tmp_path / "out" / "summary.json").exists()


def test_where_no_child_can_start_the_files_are_written_here(result, tmp_path, monkeypatch):
    import sys

    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-python-here"))
    assert save_apart(result, tmp_path / "out") == tmp_path / "out"
    assert (tmp_path / "out" / "steps.csv").read_bytes() == _saved_here(result, tmp_path / "here", "steps.csv")


def _saved_here(result, folder, name):
    result.save(folder, figures=False)
    return (folder / name).read_bytes()


def test_a_child_that_fails_says_why_and_leaves_no_pickle(result, tmp_path):
    import dataclasses

    broken = dataclasses.replace(result, steps="not a table")
    left_before = set(Path(tempfile.gettempdir()).glob("napari_mems_kin_*"))
    with pytest.raises(RuntimeError, match="writing the result in a child process failed: .*Error"):
        save_apart(broken, tmp_path / "out")
    assert set(Path(tempfile.gettempdir()).glob("napari_mems_kin_*")) == left_before
    assert not (tmp_path / "out" / "summary.json").exists()  # the transaction left nothing half-written
