"""What the GUI tests share: a workspace whose fits are a motion case's table."""

import os

import numpy as np
import pytest

# the workspace freezes the heap for the garbage collector; napari's fixture checks that each test's
# viewer is collected, which a frozen one never is (the freeze has its own test, in a fresh interpreter)
os.environ["NAPARI_MEMS_KIN_GC_FREEZE"] = "0"


@pytest.fixture
def table_workspace(make_napari_viewer):
    """``make(case, size_px=64)``: a viewer with a blank stack of the case's frames and the workspace,
    the case's table as the fits at its pixel size; returns ``(viewer, workspace)``."""

    def make(case, size_px: int = 64):
        viewer = make_napari_viewer(show=True)
        n_frames = len(case.frame_index)
        viewer.add_image(np.zeros((n_frames, size_px, size_px), np.uint16), name="stack")
        _, workspace = viewer.window.add_plugin_dock_widget("napari-mems-kin", "MEMS Kinematics")
        workspace.model.update_parameters(pixel_size_nm=case.pixel_size_nm)
        workspace.model.set_localizations(case.table, "stack", n_frames)
        return viewer, workspace

    return make
