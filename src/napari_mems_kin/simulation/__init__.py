"""Ground truth: simulated stacks of a stepping device (and of a still stage) with their truth tables."""

from .._lazy import lazy_exports

#: The modules, in the order of the method: none imports one after it (``_layout_check``).
MODULES = ("parameters", "scene", "render", "memory", "simulator", "stability", "motion_cases", "grid")

# each module's public names (its __all__), imported on first use
__getattr__, __dir__, __all__ = lazy_exports(__name__, MODULES)
