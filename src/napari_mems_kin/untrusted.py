"""Reading the small files a user gives (protocols, YAML, parameter files) as untrusted input.

A path is read only if it is a regular file (a FIFO would block, ``/dev/zero`` never ends) no
larger than a limit, checked before it is opened; YAML goes through a safe loader that refuses
aliases (a "billion laughs" expands a few lines into gigabytes) and nesting deeper than a limit
(the composer recurses); a value a message names is shown cut short (:func:`shown`), never whole.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import InputError

__all__ = ["TEXT_LIMIT_BYTES", "YAML_DEPTH_LIMIT", "read_text_file", "safe_yaml_documents", "shown"]

#: The largest protocol, YAML or parameter file read, bytes (the ones tools write are a few kB).
TEXT_LIMIT_BYTES = 1 << 20
#: The deepest nesting of YAML collections read (Picasso's YAML is two deep).
YAML_DEPTH_LIMIT = 64
#: The longest text of a value shown in a message, characters.
SHOWN_CHARACTERS = 60


def shown(value) -> str:
    """``repr(value)``, cut to :data:`SHOWN_CHARACTERS` characters with "…" (a rejected value may be
    huge: a message shows what it starts with). Containers are not formatted whole."""
    if isinstance(value, (dict, list, tuple, set)):
        return f"<a {type(value).__name__} of {len(value)} item{'s' if len(value) != 1 else ''}>"
    text = repr(value) if not isinstance(value, str) else repr(value[: SHOWN_CHARACTERS + 1])
    return text if len(text) <= SHOWN_CHARACTERS else text[: SHOWN_CHARACTERS - 1] + "…"


def read_text_file(path, what: str, limit_bytes: int = TEXT_LIMIT_BYTES, errors: str = "replace") -> str:
    """The text of ``path`` (UTF-8; undecodable bytes as ``errors`` says), checked before it is opened.

    Parameters
    ----------
    path : str or Path
        The file; a symbolic link is followed (a link to a device is a device).
    what : str
        What the file is, for the messages ("ThunderSTORM protocol").
    limit_bytes : int
        The largest size read, bytes.
    errors : str
        How bytes that are not UTF-8 are decoded (``"replace"``, or ``"strict"`` to raise
        UnicodeDecodeError).

    Raises
    ------
    InputError
        For a missing path, one that is not a regular file (a folder, FIFO, socket or device), or a
        file over ``limit_bytes``.
    """
    path = Path(path)
    try:
        status = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file; give the {what} as a file") from None
    except OSError as error:
        raise InputError(f"{path}: cannot be read ({error.strerror or error}); check the path") from None
    if not stat.S_ISREG(status.st_mode):
        kind = "a folder" if stat.S_ISDIR(status.st_mode) else "a FIFO, socket or device"
        raise InputError(f"{path}: {kind}, not a regular file; give the {what} as a file")
    if status.st_size > limit_bytes:
        raise InputError(
            f"{path}: {status.st_size} bytes, more than a {what} holds (at most {limit_bytes}); give the {what} itself"
        )
    try:
        with open(path, "rb") as handle:
            data = handle.read(limit_bytes + 1)
    except OSError as error:
        raise InputError(f"{path}: cannot be read ({error.strerror or error}); check the path") from None
    if len(data) > limit_bytes:  # it grew since it was looked at
        raise InputError(f"{path}: more than {limit_bytes} bytes, more than a {what} holds; give the {what} itself")
    return data.decode("utf-8", errors=errors)


def safe_yaml_documents(text: str, where: str) -> list:
    """The documents of a YAML text, read by PyYAML's safe loader without aliases and no deeper
    than :data:`YAML_DEPTH_LIMIT`.

    Raises
    ------
    InputError
        For an alias (``*name``), nesting too deep, or text that is not YAML, naming ``where``.
    """
    import yaml

    class _Loader(yaml.SafeLoader):
        depth = 0

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, f"an alias (*{event.anchor}) where a value is expected", event.start_mark
                )
            self.depth += 1
            if self.depth > YAML_DEPTH_LIMIT:
                raise yaml.composer.ComposerError(
                    None, None, f"collections nested more than {YAML_DEPTH_LIMIT} deep", self.peek_event().start_mark
                )
            try:
                return super().compose_node(parent, index)
            finally:
                self.depth -= 1

    try:
        return [d for d in yaml.load_all(text, Loader=_Loader) if d is not None]  # noqa: S506 (a safe loader)
    except RecursionError:
        raise InputError(f"{where}: not readable as YAML (nested too deeply); restore the file as written") from None
    except yaml.YAMLError as error:
        first = str(error).strip().splitlines()
        reason = " ".join(line.strip() for line in first[:2]) if first else "unreadable"
        raise InputError(f"{where}: not readable as YAML ({reason[:200]}); restore the file as written") from None
