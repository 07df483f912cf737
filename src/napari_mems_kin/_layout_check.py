"""The package's layout, checked: stages import only earlier stages, and no private name crosses a module.

Run ``python -m napari_mems_kin._layout_check``: it lists, for each sub-package, the parts of the
package it imports, then every violation, and exits 1 if there is one. ``tests/test_layout.py``
runs the same check.

The rules (see ``docs/develop.md``):

- The package is cut into stages in the order of the method (:data:`STAGES`). A module may import
  from its own stage or from an earlier one, never from a later one: localization knows nothing
  of kinematics, kinematics works on tables whatever made them, results only read what the
  kinematics computed.
- Inside a sub-package, the modules are in an order too (its ``__init__``'s ``MODULES``,
  :func:`module_order`): Step 1's detection never imports Step 2's seed.
- A name that starts with ``_`` is private to its module: no other module imports it.

Imports inside functions count as much as those at the top: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "napari_mems_kin"

#: The stages, earliest first; each holds the top-level modules and sub-packages of that stage.
STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("errors", "interrupt", "_lazy", "untrusted")),
    ("config", ("config",)),
    ("localization", ("localization",)),
    ("io", ("io",)),
    ("calibration", ("calibration",)),
    ("kinematics", ("kinematics",)),
    ("results", ("results",)),
    ("simulation", ("simulation",)),
    ("pipeline", ("pipeline",)),
    ("faces", ("cli", "batch", "watch", "demo", "plan", "precompile", "_layout_check")),
    ("napari", ("_widgets", "_reader", "_writer", "_sample_data")),
)


def module_order(root: Path | None = None) -> dict[str, tuple[str, ...]]:
    """The order of the modules inside each sub-package, earliest first: its ``__init__``'s
    ``MODULES`` (which it re-exports from, and which may import any of them), read from the source."""
    root = Path(__file__).parent if root is None else root
    orders = {}
    for init in sorted(root.glob("*/__init__.py")):
        for node in ast.parse(init.read_text()).body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "MODULES" for t in node.targets):
                orders[init.parent.name] = tuple(ast.literal_eval(node.value))
    return orders


@dataclass(frozen=True)
class Import:
    """One ``from ... import ...`` of the package inside the package."""

    module: str  # the importing module, dotted, without the package's name
    line: int
    target: str  # the imported module, dotted, without the package's name ("" for the package)
    names: tuple[str, ...]


def _module_name(path: Path, root: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        return ".".join(parts[:-1]), True
    return ".".join(parts), False


def package_imports(root: Path | None = None) -> list[Import]:
    """Every import of the package by its own modules (relative or absolute, at any depth)."""
    root = Path(__file__).parent if root is None else root
    found = []
    for path in sorted(root.rglob("*.py")):
        module, is_package = _module_name(path, root)
        base = module.split(".") if module else []
        if not is_package:
            base = base[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    up = node.level - 1
                    here = base[: len(base) - up] if up else base
                    target = ".".join(here + ([node.module] if node.module else []))
                elif node.module and (node.module == PACKAGE or node.module.startswith(PACKAGE + ".")):
                    target = node.module[len(PACKAGE) + 1 :]
                else:
                    continue
                found.append(Import(module, node.lineno, target, tuple(a.name for a in node.names)))
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith(PACKAGE + "."):
                        found.append(Import(module, node.lineno, alias.name[len(PACKAGE) + 1 :], ()))
    return found


def _stage_of(module: str) -> int | None:
    head = module.split(".")[0]
    for rank, (_, members) in enumerate(STAGES):
        if head in members:
            return rank
    return None


def _order_of(module: str, orders: dict[str, tuple[str, ...]]) -> tuple[str, int | None] | None:
    """``(sub-package, position)`` of a module inside a sub-package with an order, else None."""
    parts = module.split(".")
    if len(parts) < 2 or parts[0] not in orders:
        return None
    order = orders[parts[0]]
    return parts[0], order.index(parts[1]) if parts[1] in order else None


def _resolved(item: Import, name: str, modules: set[str]) -> str:
    """The module a name comes from: ``from . import interrupt`` imports the module ``interrupt``."""
    candidate = f"{item.target}.{name}" if item.target else name
    return candidate if candidate in modules else item.target


def violations(root: Path | None = None) -> list[str]:
    """Every breach of the layout's rules, one line each (empty when the layout holds)."""
    root = Path(__file__).parent if root is None else root
    modules = {_module_name(p, root)[0] for p in root.rglob("*.py")}
    orders = module_order(root)
    problems = []
    for path in sorted(root.rglob("*.py")):
        module = _module_name(path, root)[0]
        if module and _stage_of(module) is None:
            problems.append(f"{module}: in no stage; add it to STAGES in {PACKAGE}._layout_check")
        placed = _order_of(module, orders)
        if placed is not None and placed[1] is None and not path.name == "__init__.py":
            problems.append(f"{module}: not in {placed[0]}/__init__.py's MODULES; add it where it belongs")
    for item in package_imports(root):
        if item.module == "":  # the package's own __init__: the public API, re-exported lazily
            continue
        for name in item.names or ("",):
            target = _resolved(item, name, modules) if name else item.target
            where = f"{item.module}:{item.line}"
            if name.startswith("_") and not name.startswith("__") and target != item.module:
                problems.append(f"{where}: imports the private name {name} from {target or PACKAGE}")
            importer_stage, target_stage = _stage_of(item.module), _stage_of(target) if target else 0
            if importer_stage is not None and target_stage is not None and target_stage > importer_stage:
                problems.append(
                    f"{where}: {STAGES[importer_stage][0]} imports {target} of the later stage "
                    f"{STAGES[target_stage][0]}"
                )
            mine, theirs = _order_of(item.module, orders), _order_of(target, orders)
            if (
                mine
                and theirs
                and mine[0] == theirs[0]
                and mine[1] is not None
                and theirs[1] is not None
                and theirs[1] > mine[1]
                and not item.module.endswith("__init__")
            ):
                problems.append(f"{where}: imports {target}, which comes after it in {mine[0]}")
    return problems


def summary(root: Path | None = None) -> dict[str, list[str]]:
    """For each stage's member, the parts of the package it imports (modules, sorted)."""
    root = Path(__file__).parent if root is None else root
    modules = {_module_name(p, root)[0] for p in root.rglob("*.py")}
    uses: dict[str, set[str]] = {}
    for item in package_imports(root):
        head = item.module.split(".")[0] or "(package)"
        for name in item.names or ("",):
            target = _resolved(item, name, modules) if name else item.target
            if target and target.split(".")[0] != head:
                uses.setdefault(head, set()).add(target)
    return {head: sorted(targets) for head, targets in sorted(uses.items())}


def main() -> int:
    for head, targets in summary().items():
        print(f"{head}: {', '.join(targets)}")
    problems = violations()
    for problem in problems:
        print(f"layout: {problem}", file=sys.stderr)
    print(f"{len(problems)} violation(s)" if problems else "the layout holds", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
