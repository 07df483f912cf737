"""Uncertainties and statistics: the paper's numbers, and comparing two devices."""

import pytest

from napari_mems_kin.cli import main
from napari_mems_kin.uncertainty import uncertainty


def test_paper_uncertainty_numbers():
    displacement, rotation = uncertainty(0.91, 0.94, 70.7)
    assert displacement == pytest.approx(1.85, abs=0.005)
    assert rotation == pytest.approx(100.0, abs=0.05)



def test_compare_command_refuses_what_is_not_a_steps_table(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "steps.csv").write_text("")
    (tmp_path / "b" / "steps.csv").write_text("x,y\n1,2\n")
    for folders in (["a", "b"], ["b", "b"]):
        assert main(["compare", *(str(tmp_path / f) for f in folders)]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--first-n", "0"]) == 2
