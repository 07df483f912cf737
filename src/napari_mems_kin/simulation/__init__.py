"""Ground truth: simulated stacks of a stepping device (and of a still stage) with their truth tables."""

from .._lazy import lazy_exports

#: Each public name and the module it lives in.
_WHERE = {
    "PRESETS": "parameters",
    "SimulationParameters": "parameters",
    "simulation_parameters": "parameters",
    "Scene": "scene",
    "SimulationTruth": "scene",
    "background_photons": "scene",
    "draw_scene": "scene",
    "render_frames": "render",
    "stack_dtype": "render",
    "stack_shape": "render",
    "check_stack_fits": "memory",
    "check_truth_fits": "memory",
    "simulate": "simulator",
    "simulate_truth": "simulator",
    "write_simulation": "simulator",
    "TRUTH_STAGE_COLUMNS": "stability",
    "simulate_stability_table": "stability",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__ = sorted(_WHERE)
