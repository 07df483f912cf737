"""The microscope's scale and distortion, measured: a grid of known pitch fitted as a lattice seen
through a pixel size per axis, a rotation and a radial distortion (issue 27).
"""

from .._lazy import lazy_exports

#: The modules, in the order of the method: none imports one after it (``_layout_check``).
MODULES = ("lattice", "correction")

# each module's public names (its __all__), imported on first use
__getattr__, __dir__, __all__ = lazy_exports(__name__, MODULES)
