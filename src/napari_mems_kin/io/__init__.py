"""Reading and writing: image stacks and their pixel size, OME-TIFF, atomic writes, output locks
and transactions, other tools' localization tables.
"""

from .._lazy import lazy_exports

#: Each public name and the module it lives in.
_WHERE = {
    "atomic_path": "stacks",
    "atomic_write_bytes": "stacks",
    "atomic_write_text": "stacks",
    "available_memory_bytes": "stacks",
    "check_output_folder": "stacks",
    "folder_transaction": "stacks",
    "format_bytes": "stacks",
    "open_stack": "stacks",
    "output_lock": "stacks",
    "output_path": "stacks",
    "pixel_size_for": "stacks",
    "read_pixel_size_nm": "stacks",
    "resolve_pixel_size": "stacks",
    "write_ome_tiff": "stacks",
    "LocalizationTable": "tables",
    "PICASSO": "tables",
    "PICASSO_DTYPE": "tables",
    "TABLE_COLUMNS": "tables",
    "THUNDERSTORM": "tables",
    "analyze_table": "tables",
    "is_localization_table": "tables",
    "read_localization_table": "tables",
    "read_thunderstorm_values": "tables",
    "thunderstorm_protocol_path": "tables",
    "thunderstorm_protocol_pixel_size": "tables",
    "write_picasso_hdf5": "tables",
    "write_thunderstorm_csv": "tables",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__ = sorted(_WHERE)
