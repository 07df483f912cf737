"""Results: the summary's record of the parameters, saving, and the hashes."""

import dataclasses
import hashlib
import json

import numpy as np
import pytest

from napari_mems_kin import InputError, Parameters, analyze, simulate
from napari_mems_kin.io.files import file_sha256
from napari_mems_kin.results.result import FIGURES, RESULT_FILES, stack_sha256

PIXEL_NM = 46.82


@pytest.fixture(scope="module")
def result():
    stack, _ = simulate("small", n_positions=8, seed=6)
    return analyze(stack, pixel_size_nm=PIXEL_NM, k=4.5, first_n=3)


def test_summary_records_every_parameter_and_the_phase_used(result):
    parameters = result.summary["parameters"]
    assert set(parameters) == {f.name for f in dataclasses.fields(Parameters)} | {
        "phase_used",
        "reference_correction_used",
    }
    assert parameters["k"] == 4.5 and parameters["first_n"] == 3 and parameters["pixel_size_nm"] == PIXEL_NM
    recorded = ("phase_used", "reference_correction_used")
    assert result.parameters == Parameters.from_mapping({k: v for k, v in parameters.items() if k not in recorded})
    json.dumps(result.summary)  # JSON as it is


def test_save_writes_the_contract_and_never_over_results_unasked(result, tmp_path):
    out = result.save(tmp_path / "out")
    assert all((out / name).is_file() for name in RESULT_FILES)
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(FIGURES)
    before = (out / "summary.json").read_bytes()
    with pytest.raises(InputError, match="already holds"):
        result.save(out)
    assert (out / "summary.json").read_bytes() == before
    result.save(out, force=True, figures=False)
    with pytest.raises(InputError, match="is a file"):
        result.save(out / "summary.json")


def test_hashes(tmp_path):
    data = np.arange(24, dtype=np.uint16).reshape(2, 3, 4)
    assert stack_sha256(data) == hashlib.sha256(data.tobytes()).hexdigest()
    (tmp_path / "f").write_bytes(b"abc")
    assert file_sha256(tmp_path / "f") == hashlib.sha256(b"abc").hexdigest()
