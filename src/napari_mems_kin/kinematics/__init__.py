"""From localizations to motion: tracks, bodies and roles, registration (poses), steps and rests,
uncertainties with autocorrelation, the GUM budget, stage stability.
"""

from .._lazy import lazy_exports

#: The modules, in the order of the method: none imports one after it (``_layout_check``).
MODULES = (
    "medians",
    "hac",
    "budget",
    "tracks",
    "regions",
    "registration",
    "steps",
    "bodies",
    "focus",
    "uncertainties",
    "compare",
    "smoothing",
    "stability",
    "provisional",
)

# each module's public names (its __all__), imported on first use
__getattr__, __dir__, __all__ = lazy_exports(__name__, MODULES)
