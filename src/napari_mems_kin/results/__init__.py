"""A measurement's result: its tables and summary, its figures and its HTML report."""

from .._lazy import lazy_exports

#: The modules, in the order of the method: none imports one after it (``_layout_check``).
MODULES = ("decisions", "figures", "report", "result", "apart")

# each module's public names (its __all__), imported on first use
__getattr__, __dir__, __all__ = lazy_exports(__name__, MODULES)
