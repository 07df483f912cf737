"""The ahead-of-time compilation ``./run setup`` runs: every kernel variant goes through once."""

from napari_mems_kin.precompile import precompile


def test_precompile_runs_every_kernel_variant():
    assert precompile() > 0
