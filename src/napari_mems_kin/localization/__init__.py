"""Steps 1-3 of the method: detection (threshold and area opening), the analytic seed of eq. (4),
the batched fit of eq. (3), the precision of eq. (1)-(2), and the localization table.
"""

from .._lazy import lazy_exports

#: The modules, in the order of the method: none imports one after it (``_layout_check``).
MODULES = ("schema", "detection", "seed", "fit", "precision", "localizer")

# each module's public names (its __all__), imported on first use
__getattr__, __dir__, __all__ = lazy_exports(__name__, MODULES)
