"""The parameter model: every option of the method, with its unit, range and default."""

from .._lazy import lazy_exports

#: The modules, in the order of the method: none imports one after it (``_layout_check``).
MODULES = ("spec", "parameters")

# each module's public names (its __all__), imported on first use
__getattr__, __dir__, __all__ = lazy_exports(__name__, MODULES)
