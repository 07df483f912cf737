# pre-commit install  (pre-commit is in the "dev" extra: .venv/bin/pip install -e ".[dev]")
# The hooks run the venv's ruff, the same as ./run test, so nothing is fetched from the network.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types: [python]
      - id: layout
        name: layout check (stages, private names)
        entry: .venv/bin/python -m napari_mems_kin._layout_check
        language: system
        pass_filenames: false
        files: ^src/
