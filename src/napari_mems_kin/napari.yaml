name: napari-mems-kin
display_name: MEMS Kinematics
contributions:
  commands:
    - id: napari-mems-kin.get_reader
      python_name: napari_mems_kin._reader:napari_get_reader
      title: Open a TIFF/OME-TIFF stack with its pixel size
    - id: napari-mems-kin.make_scratch_drive_sample
      python_name: napari_mems_kin._sample_data:make_scratch_drive_sample
      title: Simulated scratch drive
    - id: napari-mems-kin.detect
      python_name: napari_mems_kin._widgets:DetectWidget
      title: Detect (threshold and ROIs, live preview)
    - id: napari-mems-kin.fit
      python_name: napari_mems_kin._widgets:FitWidget
      title: Fit (Gaussian localization of every frame)
    - id: napari-mems-kin.constellation
      python_name: napari_mems_kin._widgets:ConstellationWidget
      title: Constellation (device and reference particles)
    - id: napari-mems-kin.inspector
      python_name: napari_mems_kin._widgets:InspectorWidget
      title: Fit inspector (flagged fits, data, model, residual)
    - id: napari-mems-kin.trajectory
      python_name: napari_mems_kin._widgets:TrajectoryWidget
      title: Trajectory (registration, steps, uncertainties, export)
    - id: napari-mems-kin.write_localizations
      python_name: napari_mems_kin._writer:write_localizations
      title: Save localizations (Points layer) as CSV
  readers:
    - command: napari-mems-kin.get_reader
      accepts_directories: false
      filename_patterns: ["*.tif", "*.tiff", "*.ome.tif", "*.ome.tiff"]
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
    - command: napari-mems-kin.detect
      display_name: Detect
    - command: napari-mems-kin.fit
      display_name: Fit
    - command: napari-mems-kin.constellation
      display_name: Constellation
    - command: napari-mems-kin.inspector
      display_name: Fit inspector
    - command: napari-mems-kin.trajectory
      display_name: Trajectory
