"""The package's layout holds: stages import only earlier stages, and no private name crosses a module."""

import subprocess
import sys

from napari_mems_kin import _layout_check


def test_no_stage_imports_a_later_one_and_no_private_name_crosses_a_module():
    assert _layout_check.violations() == []


def test_the_check_finds_what_it_is_for(tmp_path):
    """A backward import, a private name imported from another module and a module in no stage
    are each reported (a copy of the rules on a made-up package)."""
    package = tmp_path / "pkg"
    (package / "localization").mkdir(parents=True)
    (package / "kinematics").mkdir()
    (package / "localization" / "__init__.py").write_text('MODULES = ("detection", "seed")\n')
    (package / "kinematics" / "__init__.py").write_text("")
    (package / "kinematics" / "steps.py").write_text("def _helper():\n    pass\n")
    (package / "localization" / "detection.py").write_text(
        "from ..kinematics.steps import _helper\nfrom .seed import median\n"
    )
    (package / "localization" / "seed.py").write_text("median = 1\n")
    (package / "stray.py").write_text("")
    found = "\n".join(_layout_check.violations(package))
    assert "localization imports kinematics.steps of the later stage kinematics" in found
    assert "imports the private name _helper from kinematics.steps" in found
    assert "imports localization.seed, which comes after it in localization" in found
    assert "stray: in no stage" in found


def test_the_check_runs_as_a_module():
    done = subprocess.run([sys.executable, "-m", "napari_mems_kin._layout_check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "the layout holds" in done.stderr and "pipeline:" in done.stdout
