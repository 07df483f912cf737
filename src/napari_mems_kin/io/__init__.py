"""Reading and writing: image stacks and their pixel size, OME-TIFF, atomic writes, output locks
and transactions, stacks read as they are written, other tools' localization tables.
"""

from .._lazy import lazy_exports

#: Each public name and the module it lives in.
_WHERE = {
    "atomic_path": "transactions",
    "atomic_write_bytes": "transactions",
    "atomic_write_text": "transactions",
    "available_memory_bytes": "files",
    "check_output_folder": "transactions",
    "file_sha256": "files",
    "folder_transaction": "transactions",
    "FrameSource": "growing",
    "GrowingTiff": "growing",
    "TiffFolder": "growing",
    "frame_source": "growing",
    "format_bytes": "files",
    "open_stack": "stacks",
    "output_lock": "transactions",
    "output_path": "transactions",
    "pixel_size_of_tiff": "ome",
    "read_pixel_size_nm": "ome",
    "resolve_pixel_size": "stacks",
    "tifffile_log": "ome",
    "TifffileLog": "ome",
    "write_ome_tiff": "ome",
    "LocalizationTable": "tables",
    "PICASSO": "tables",
    "PICASSO_DTYPE": "tables",
    "TABLE_COLUMNS": "tables",
    "THUNDERSTORM": "tables",
    "is_localization_table": "tables",
    "read_localization_table": "tables",
    "read_thunderstorm_positions": "tables",
    "read_thunderstorm_values": "tables",
    "thunderstorm_protocol_path": "tables",
    "thunderstorm_protocol_pixel_size": "tables",
    "write_picasso_hdf5": "tables",
    "write_thunderstorm_csv": "tables",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__ = sorted(_WHERE)
