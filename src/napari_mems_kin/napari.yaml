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
  readers:
    - command: napari-mems-kin.get_reader
      accepts_directories: false
      filename_patterns: ["*.tif", "*.tiff", "*.ome.tif", "*.ome.tiff"]
  sample_data:
    - command: napari-mems-kin.make_scratch_drive_sample
      display_name: Simulated scratch drive
      key: scratch_drive
