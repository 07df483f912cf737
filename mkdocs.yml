site_name: napari-mems-kin
site_description: Nanometre-scale kinematics of MEMS devices by super-resolution fluorescence microscopy, in napari and on the command line
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - content.code.copy

nav:
  - Overview: index.md
  - Using it:
      - The napari workspace: napari.md
      - The command line and its parameters: cli.md
  - The method, step by step:
      - "The simulator: ground truth": simulator.md
      - "Localization (Steps 1-3)": localization.md
      - "Kinematics: tracks, roles, registration, steps": kinematics.md
      - Uncertainties: uncertainties.md
  - Beyond the paper:
      - Tables from ThunderSTORM and Picasso: tables.md
      - Many stacks (batch): batch.md
      - Live mode (watch): live.md
      - Stage stability: stability.md
      - "Accuracy: scale, distortion, focus": calibration.md
      - Where we read the paper differently: paper.md
  - Developing: develop.md
  - API reference:
      - The top-level API: api/index.md
      - config: api/config.md
      - localization: api/localization.md
      - io: api/io.md
      - calibration: api/calibration.md
      - kinematics: api/kinematics.md
      - results: api/results.md
      - simulation: api/simulation.md
      - "Faces: pipeline, cli, batch, watch, demo": api/faces.md
  - Changelog: changelog.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            show_submodules: false
            merge_init_into_class: true
