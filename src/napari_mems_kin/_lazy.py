"""Lazy re-exports: a package's public names imported from their modules on first use.

The command line must start (and take a Ctrl-C) before numba, scipy and pandas are loaded, so
neither the top-level package nor its sub-packages import their modules eagerly. A sub-package
names its modules in order (``MODULES``) and re-exports what each declares public (its
``__all__``), read from the module's source without importing it: each name is declared once,
in its module.
"""

from __future__ import annotations

import ast
import importlib
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

#: A module's ``__all__``: a literal list or tuple of names at the start of a line.
_ALL = re.compile(r"^__all__\s*=\s*(\[.*?\]|\(.*?\))", re.S | re.M)


def declared_names(path: str | Path) -> list[str]:
    """The names a module's source declares public: its ``__all__``, a literal list or tuple.

    Raises
    ------
    LookupError
        If the module declares no ``__all__``.
    """
    found = _ALL.search(Path(path).read_text(encoding="utf-8"))
    if found is None:
        raise LookupError(f"{path} declares no __all__")
    return list(ast.literal_eval(found.group(1)))


def lazy_exports(
    package: str, exports: Sequence[str] | Mapping[str, Sequence[str]]
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """The ``__getattr__``, ``__dir__`` and ``__all__`` of ``package``, which re-exports, for each
    module of ``exports`` (relative to the package, without the leading dot), the names
    ``exports[module]``, or, given a sequence of modules, each one's ``__all__``. The map of
    each name to its module is recorded as the package's ``_WHERE``.

    Raises
    ------
    ValueError
        If a name is exported from two modules.
    """
    namespace = importlib.import_module(package).__dict__
    if not isinstance(exports, Mapping):
        folder = Path(namespace["__file__"]).parent
        exports = {module: declared_names(folder / f"{module.replace('.', '/')}.py") for module in exports}
    where: dict[str, str] = {}
    for module, names in exports.items():
        for name in names:
            if name in where:
                raise ValueError(f"{package}: {name} is exported from both {where[name]} and {module}")
            where[name] = module
    namespace["_WHERE"] = where

    def __getattr__(name: str):
        if name in where:
            value = getattr(importlib.import_module(f".{where[name]}", package), name)
            namespace[name] = value
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(where))

    return __getattr__, __dir__, sorted(where)
