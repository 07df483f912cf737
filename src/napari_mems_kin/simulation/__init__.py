"""Ground truth: simulated stacks of a stepping device (and of a still stage) with their truth tables.
"""

from .._lazy import lazy_exports

#: Each public name and the module it lives in.
_WHERE = {
    "PRESETS": "simulator",
    "SimulationParameters": "simulator",
    "SimulationTruth": "simulator",
    "render_frames": "simulator",
    "simulate": "simulator",
    "simulate_truth": "simulator",
    "simulation_parameters": "simulator",
    "write_simulation": "simulator",
    "TRUTH_STAGE_COLUMNS": "stability",
    "simulate_stability_table": "stability",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__ = sorted(_WHERE)
