"""The parameter model: every option of the method, with its unit, range and default."""

from .._lazy import lazy_exports

#: Each public name and the module it lives in.
_WHERE = {
    "GROUPS": "parameters",
    "LOCALIZE_GROUPS": "parameters",
    "Parameters": "parameters",
    "Spec": "spec",
    "flag_words": "parameters",
    "jsonable": "spec",
    "read_parameter_file": "parameters",
    "spec_of": "parameters",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__ = sorted(_WHERE)
