"""Checks on a saved model's file before SB3 reads it, so a missing, truncated or damaged zip is named with its fault."""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

#: What ``save()`` always writes into a model zip (SB3's layout).
MODEL_ZIP_ENTRIES = ("data", "policy.pth")


class ModelFileError(ValueError):
    """A model file exists but cannot be a loadable model: not a zip, truncated, damaged, or missing entries."""


def check_model_zip(path: str | Path) -> Path:
    """The model zip at ``path`` (or ``path.zip``, as ``save()`` names it), checked whole; raises naming the file.

    :raises FileNotFoundError: neither ``path`` nor ``path.zip`` is a file
    :raises ModelFileError: the file is not a zip (truncated or foreign), fails its CRC check, or lacks SB3's entries
    """
    path = Path(path)
    candidates = [path] if path.suffix == ".zip" else [path, Path(f"{path}.zip")]
    found = next((candidate for candidate in candidates if candidate.is_file()), None)
    if found is None:
        tried = " nor at ".join(f"'{candidate}'" for candidate in candidates)
        folder = f" ('{path}' is a folder)" if path.is_dir() else ""
        raise FileNotFoundError(f"No model file at {tried}{folder}. Pass the path given to model.save().")
    size = found.stat().st_size
    if not zipfile.is_zipfile(found):
        with open(found, "rb") as file:
            head = file.read(4)
        fault = (
            "truncated: it starts as a zip but its end (the zip directory) is missing, as when a copy or save stops early"
            if head == b"PK\x03\x04"
            else "not a zip file at all"
        )
        raise ModelFileError(f"Model file '{found}' ({size} bytes) is {fault}. Save or copy the model again.")
    try:
        with zipfile.ZipFile(found) as archive:
            missing = [name for name in MODEL_ZIP_ENTRIES if name not in archive.namelist()]
            damaged = None if missing else archive.testzip()
    except (zipfile.BadZipFile, EOFError, zlib.error) as error:
        raise ModelFileError(f"Model file '{found}' ({size} bytes) is a damaged zip ({error}). Save or copy it again.") from (
            error
        )
    if missing and _first_entry_name(found) == MODEL_ZIP_ENTRIES[0]:
        # SB3 writes 'data' first; a directory without it belongs to a zip nested inside (a .pth), so the end is cut off
        raise ModelFileError(
            f"Model file '{found}' ({size} bytes) is truncated: it starts as a model zip but its own zip directory is "
            "missing, as when a copy or save stops early. Save or copy the model again."
        )
    if missing:
        raise ModelFileError(
            f"Model file '{found}' is a zip without {missing}: it was not written by model.save() of an SB3 algorithm, "
            "or it lost entries. Save the model again."
        )
    if damaged is not None:
        raise ModelFileError(f"Model file '{found}' is corrupt: entry '{damaged}' fails its CRC check. Save or copy it again.")
    return found


def _first_entry_name(path: Path) -> str | None:
    """The name in the zip's first local file header (bytes 26-29: name and extra lengths; the name at 30)."""
    with open(path, "rb") as file:
        header = file.read(30)
        if len(header) < 30 or header[:4] != b"PK\x03\x04":
            return None
        name_length = int.from_bytes(header[26:28], "little")
        return file.read(name_length).decode("utf-8", errors="replace")
