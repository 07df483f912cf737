"""The documentation site: it builds without a warning, and its API pages cover the package.

The API pages document modules (``::: napari_mems_kin.<module>``), not the lazy re-exports of the
sub-packages, which static analysis does not see; these tests keep the pages and the package in
step: every public name is in the site's inventory under the module it lives in, and every public
module has a directive.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

import napari_mems_kin

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "napari_mems_kin"
SUBPACKAGES = ("config", "localization", "io", "kinematics", "results", "simulation")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> tuple[Path, str]:
    """The site built once (``mkdocs build --strict``) and the build's output."""
    out = tmp_path_factory.mktemp("site")
    mkdocs = Path(sys.executable).parent / "mkdocs"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    done = subprocess.run(
        [str(mkdocs), "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    output = done.stdout + done.stderr
    assert done.returncode == 0, output
    return out, output


def test_the_site_builds_without_a_warning(site):
    _, output = site
    assert "WARNING" not in output, output


def inventory(site_dir: Path) -> set[str]:
    """The names in the site's ``objects.inv``: a 4-line header, then zlib-compressed lines."""
    data = (site_dir / "objects.inv").read_bytes()
    body = data.split(b"\n", 4)[4]
    return {line.split(" ", 1)[0] for line in zlib.decompress(body).decode().splitlines() if line}


def public_names() -> list[str]:
    """Every public name of the package, as ``napari_mems_kin.<module>.<name>`` where it lives."""
    names = ["napari_mems_kin.errors.InputError"]
    names += [f"napari_mems_kin.{module}.{name}" for name, module in napari_mems_kin._WHERE.items()]
    assert set(napari_mems_kin.__all__) - {"__version__"} == {"InputError", *napari_mems_kin._WHERE}
    for sub in SUBPACKAGES:
        package = importlib.import_module(f"napari_mems_kin.{sub}")
        assert package.__all__ == sorted(package._WHERE)
        names += [f"napari_mems_kin.{sub}.{package._WHERE[name]}.{name}" for name in package.__all__]
    return names


def test_every_public_name_is_in_the_api_pages(site):
    site_dir, _ = site
    documented = inventory(site_dir)
    missing = [name for name in public_names() if name not in documented]
    assert not missing, f"not in the API pages (docs/api/*.md): {missing}"


def public_modules() -> list[str]:
    """The dotted names of the package's public modules (no ``_`` name, no ``__init__``, no _widgets)."""
    modules = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if any(part.startswith("_") for part in parts):
            continue
        modules.append("napari_mems_kin." + ".".join(parts))
    return modules


def test_every_public_module_has_an_api_page():
    directives = set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        directives |= set(re.findall(r"^:::\s*(\S+)", page.read_text(encoding="utf-8"), re.MULTILINE))
    modules = public_modules()
    assert "napari_mems_kin.pipeline" in modules
    missing = [module for module in modules if module not in directives]
    assert not missing, f"modules without a '::: module' directive in docs/api/*.md: {missing}"
