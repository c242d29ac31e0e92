"""Files on disk: output folders that never lose a user's file (`files`) and TOML text of
design data (`toml_writer`).
"""

from __future__ import annotations

from .files import (
    RECORD_NAME,
    OutputConflictError,
    OutputFolder,
    atomic_path,
    output_file,
    signals_held,
    write_text_atomic,
)
from .toml_writer import toml_document, toml_value

__all__ = [
    "RECORD_NAME",
    "OutputConflictError",
    "OutputFolder",
    "atomic_path",
    "output_file",
    "signals_held",
    "toml_document",
    "toml_value",
    "write_text_atomic",
]
