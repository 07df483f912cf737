"""The npe2 manifest is valid and every contribution imports."""

import subprocess
import sys
from pathlib import Path

import napari_mems_kin


def test_npe2_validate_with_imports():
    npe2 = Path(sys.executable).parent / "npe2"
    done = subprocess.run(
        [str(npe2), "validate", "napari-mems-kin", "--imports"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "valid" in (done.stdout + done.stderr).lower()


def test_core_imports_no_qt():
    code = (
        "import sys, napari_mems_kin, napari_mems_kin.simulation.simulator, napari_mems_kin.cli, "
        "napari_mems_kin.io.stacks; "
        "bad = [m for m in sys.modules if m.split('.')[0] in "
        "('qtpy', 'PyQt5', 'PyQt6', 'PySide2', 'PySide6', 'napari')]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
    assert napari_mems_kin.__version__ != "0.0.0+unknown"
