"""Reading and writing: image stacks and their pixel size, OME-TIFF, atomic writes, output locks
and transactions, stacks read as they are written, other tools' localization tables.
"""

from .._lazy import lazy_exports

#: The modules, in the order of the method: none imports one after it (``_layout_check``).
MODULES = ("files", "transactions", "ome", "stacks", "growing", "tables")

# each module's public names (its __all__), imported on first use
__getattr__, __dir__, __all__ = lazy_exports(__name__, MODULES)
