name: napari-mems-kin
display_name: MEMS Kinematics
contributions:
  commands:
    - id: napari-mems-kin.get_reader
      python_name: napari_mems_kin._reader:napari_get_reader
      title: Open a TIFF/OME-TIFF stack with its pixel size, or a ThunderSTORM/Picasso localization table as points
    - id: napari-mems-kin.make_scratch_drive_sample
      python_name: napari_mems_kin._sample_data:make_scratch_drive_sample
      title: Simulated scratch drive
    - id: napari-mems-kin.workspace
      python_name: napari_mems_kin._widgets:WorkspaceWidget
      title: MEMS Kinematics (calibration, detect, fit, constellation, inspect, trajectory)
    - id: napari-mems-kin.plots
      python_name: napari_mems_kin._widgets:PlotsWidget
      title: Kinematics plots (steps, rests, trajectory, orientation, step sizes; linked to the viewer)
    - id: napari-mems-kin.write_localizations
      python_name: napari_mems_kin._writer:write_localizations
      title: Save localizations (Points layer) as CSV
  readers:
    - command: napari-mems-kin.get_reader
      accepts_directories: false
      filename_patterns: ["*.tif", "*.tiff", "*.ome.tif", "*.ome.tiff", "*.csv", "*.hdf5", "*.h5"]
  writers:
    - command: napari-mems-kin.write_localizations
      layer_types: ["points"]
      filename_extensions: [".csv"]
      display_name: Localizations CSV
  sample_data:
    - command: napari-mems-kin.make_scratch_drive_sample
      display_name: Simulated scratch drive
      key: scratch_drive
  widgets:
    - command: napari-mems-kin.workspace
      display_name: MEMS Kinematics
    - command: napari-mems-kin.plots
      display_name: Kinematics plots
