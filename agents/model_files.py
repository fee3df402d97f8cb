"""Model files: the atomic replace every written file goes through, and an SB3 zip's members.

A policy zip is an ordinary Stable-Baselines3 save (its ``data`` member is JSON, read here
without unpickling anything) with one extra member, :data:`METADATA_NAME`, which
:func:`agents.policy.save_policy` writes and :meth:`agents.policy.PolicyAgent.load` reads.

:func:`replace_atomically` is the project's one way to write a file: fill a uniquely named
temporary file in the target's folder, flush it to disk (``fsync``), give it the mode a new
file gets under the process's umask and move it onto the target with :func:`os.replace`, so
a reader never sees a partial file and two writers never share a temporary name.
``harness.files.write_text_atomic`` calls it for every file the harness writes.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omr_gym.validation import non_negative_int

__all__ = [
    "METADATA_NAME",
    "read_metadata",
    "read_zip",
    "replace_atomically",
    "saved_timesteps",
    "write_metadata",
]

#: The zip member holding the metadata that :class:`agents.policy.PolicyAgent` reads.
METADATA_NAME = "omr_gym.json"


def replace_atomically(target: str | os.PathLike[str], fill: Callable[[Path], object], suffix: str = ".tmp") -> None:
    """Write ``target`` in one step: ``fill`` a temporary file beside it, then move that onto it.

    The temporary file is unique (``tempfile.mkstemp`` in the target's folder), flushed to
    disk before the move, and given mode ``0o666`` minus the umask (mkstemp's 0600 would
    make the file private).  If ``fill`` or the move fails, the temporary file is removed
    and ``target`` is left as it was.

    Args:
        target: The file to write; its folder must exist.
        fill: Writes the content to the temporary file whose path it is given.
        suffix: The temporary file's suffix (``".zip"`` for an SB3 save, which appends
            ``.zip`` to a name without it).
    """
    target = Path(target)
    fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        fill(tmp)
        with open(tmp, "r+b") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def read_zip(zip_path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The SB3 ``data`` member of a model zip (raw JSON, nothing unpickled) and its metadata.

    Args:
        zip_path: The SB3 zip.

    Returns:
        ``(data, metadata)``; ``metadata`` is None when the zip has no :data:`METADATA_NAME`.

    Raises:
        FileNotFoundError: There is no file at ``zip_path``.
        ValueError: The file is not a zip, has no ``data`` member, or a member is not a JSON object.
    """
    zip_path = Path(zip_path)
    if not zip_path.is_file():
        raise FileNotFoundError(f"no model file at {zip_path}")
    try:
        with zipfile.ZipFile(zip_path) as archive:
            names = archive.namelist()
            data = archive.read("data") if "data" in names else None
            meta = archive.read(METADATA_NAME) if METADATA_NAME in names else None
    except zipfile.BadZipFile as e:
        raise ValueError(f"{zip_path} is not a zip file (an SB3 save)") from e
    if data is None:
        raise ValueError(f"{zip_path} has no 'data' member: it is not a Stable-Baselines3 save")
    raw, metadata = json.loads(data), None if meta is None else json.loads(meta)
    for name, value in (("data", raw), (METADATA_NAME, metadata)):
        if value is not None and not isinstance(value, dict):
            raise ValueError(f"the {name} member of {zip_path} is not a JSON object")
    return raw, metadata


def write_metadata(zip_path: str | os.PathLike[str], metadata: dict[str, Any]) -> None:
    """Add (or replace) the ``omr_gym.json`` member of an SB3 zip, atomically.

    Args:
        zip_path: The SB3 zip, rewritten in place.
        metadata: JSON-serialisable metadata (other values are written with ``str``).
    """
    zip_path = Path(zip_path)
    with zipfile.ZipFile(zip_path) as archive:
        members = {name: archive.read(name) for name in archive.namelist() if name != METADATA_NAME}
    text = json.dumps(metadata, indent=2, sort_keys=True, default=str)

    def fill(tmp: Path) -> None:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for name, data in members.items():
                archive.writestr(name, data)
            archive.writestr(METADATA_NAME, text)

    replace_atomically(zip_path, fill, suffix=".zip")


def read_metadata(zip_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``omr_gym.json`` member of an SB3 zip.

    Args:
        zip_path: The SB3 zip.

    Returns:
        The metadata as a dict.

    Raises:
        FileNotFoundError: There is no file at ``zip_path``.
        ValueError: The file is not a zip, has no ``omr_gym.json`` or holds no JSON object.
    """
    metadata = read_zip(zip_path)[1]
    if metadata is None:
        raise ValueError(f"{zip_path} has no {METADATA_NAME}: save models with agents.policy.save_policy")
    return metadata


def saved_timesteps(zip_path: str | os.PathLike[str]) -> int:
    """The step count (``num_timesteps``) of an SB3 model zip, read from its ``data`` member.

    Nothing is unpickled and no model is built.

    Args:
        zip_path: The SB3 zip.

    Returns:
        The number of environment steps the model was trained for.

    Raises:
        ValueError: The file is missing or not an SB3 model zip, or its step count is not a
            non-negative integer.
    """
    try:
        steps = read_zip(zip_path)[0]["num_timesteps"]
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{zip_path} is not a Stable-Baselines3 model zip ({exc})") from None
    return non_negative_int(f"the step count (num_timesteps) of {zip_path}", steps)
