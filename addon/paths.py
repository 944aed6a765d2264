"""Safe output file names from object names, and the check that a path stays inside a folder.

Pure Python (no bpy): object names are user data and may contain path separators, ``..``,
absolute paths, Windows device names or hundreds of characters; nothing derived from them may
ever leave the output folder or overwrite another object's file.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
import unicodedata

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.model.errors import InputError

# Windows device names are reserved with or without an extension ("CON", "con.exr", "COM1.txt").
_RESERVED = {"CON", "PRN", "AUX", "NUL", "CONIN$", "CONOUT$"}
_RESERVED |= {f"COM{i}" for i in range(10)} | {f"LPT{i}" for i in range(10)}
_RESERVED |= {f"COM{c}" for c in "\u00b9\u00b2\u00b3"} | {f"LPT{c}" for c in "\u00b9\u00b2\u00b3"}
# Characters that are path separators or invalid in file names on Windows, plus controls.
_BAD_CHARS = re.compile(r'[<>:"/\\|?*\x00-\x1f\x7f]')
MAX_STEM_BYTES = 120
"""UTF-8 bytes kept of a name (file systems allow 255 bytes; leaves room for suffix + extension)."""


def _truncate_utf8(text: str, max_bytes: int) -> str:
    data = text.encode("utf-8")
    if len(data) <= max_bytes:
        return text
    return data[:max_bytes].decode("utf-8", errors="ignore")


def sanitize_stem(name: str, fallback: str = "object") -> str:
    """A file-name stem made from ``name`` that is safe on Linux, macOS and Windows.

    Path separators, ``:``, wildcard and control characters become ``_``; leading and trailing
    dots and spaces are stripped (so ``..`` and hidden names cannot appear); Windows device names
    get a leading ``_``; the result is NFC-normalised, capped at :data:`MAX_STEM_BYTES` UTF-8
    bytes, and never empty. Unicode letters are kept.
    """
    stem = unicodedata.normalize("NFC", str(name))
    stem = _BAD_CHARS.sub("_", stem)
    stem = stem.strip(" .")
    stem = _truncate_utf8(stem, MAX_STEM_BYTES).rstrip(" .")
    if not stem:
        stem = fallback
    if stem.split(".")[0].rstrip(" ").upper() in _RESERVED:
        stem = "_" + stem
    return stem


def unique_file_names(names, extension: str = ".exr", taken=()) -> list[str]:
    """Distinct safe file names (``stem + extension``) for ``names``, in order.

    Names that sanitise to the same stem, including ones that differ only in case (which
    collide on case-insensitive file systems), get ``-2``, ``-3``, ... suffixes. ``taken`` are
    file names already used in the folder (compared case-insensitively too).
    """
    used = {t.casefold() for t in taken}
    out = []
    for name in names:
        stem = sanitize_stem(name)
        candidate = stem + extension
        k = 2
        while candidate.casefold() in used:
            candidate = f"{stem}-{k}{extension}"
            k += 1
        used.add(candidate.casefold())
        out.append(candidate)
    return out


def is_inside(base: str, path: str) -> bool:
    """True if ``path`` resolves (symlinks followed) to ``base`` itself or somewhere below it."""
    base_real = os.path.realpath(base)
    path_real = os.path.realpath(path)
    try:
        return os.path.commonpath([base_real, path_real]) == base_real
    except ValueError:  # different drives on Windows
        return False


def child_path(base: str, file_name: str) -> str:
    """``base/file_name``, raising ``ValueError`` if it would resolve outside ``base``."""
    path = os.path.join(base, file_name)
    if (
        file_name in ("", ".", "..")
        or os.path.basename(file_name) != file_name
        or not is_inside(base, path)
    ):
        raise ValueError(f"refusing to write {file_name!r} outside {base!r}")
    return path


def ensure_writable_dir(path: str) -> list[str]:
    """Create the folder ``path`` if needed and check that files can be written into it.

    A folder without any write permission bit counts as read-only even for a user (root)
    whom the system would let write. Raises :class:`InputError` with a one-line reason.

    Returns
    -------
    list of str
        The folders this call created, deepest first (for :func:`remove_empty_dirs`).
    """
    path = os.path.abspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise InputError(f"the output folder {path} exists and is not a folder")
    missing = []
    probe = path
    while not os.path.exists(probe):
        missing.append(probe)
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        remove_empty_dirs(missing)
        raise InputError(f"cannot create the output folder {path}: {e.strerror}") from None
    if not os.stat(path).st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH):
        raise InputError(f"the output folder {path} is read-only")
    try:
        fd, test = tempfile.mkstemp(prefix=".radiosity_baker-", suffix=".probe", dir=path)
        os.close(fd)
        os.remove(test)
    except OSError as e:
        remove_empty_dirs(missing)
        raise InputError(f"cannot write to the output folder {path}: {e.strerror}") from None
    return missing


def remove_empty_dirs(folders) -> None:
    """Remove each of ``folders`` (deepest first) that is empty; errors are ignored."""
    for folder in folders:
        try:
            os.rmdir(folder)
        except OSError:
            pass
