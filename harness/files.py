"""Files the harness writes: atomic writes, the output folder's checks and swap, the machine.

Every file is written through a uniquely named temporary file in its own folder and moved
into place with :func:`os.replace`, so a reader never sees a partial file and two writers
never share a temporary name.  :class:`OutputDir` goes further for a whole run: it checks
the folder before any work, stages every file of the run in a fresh hidden sibling folder,
and swaps them in under a lock, so the folder always holds one run's files.  A stop signal
during the swap takes effect after it (:func:`harness.signals.deferred`); a folder that
cannot take the files (a full or vanished disk) keeps them elsewhere (:class:`PublishError`).
"""

from __future__ import annotations

import json
import math
import os
import platform
import secrets
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.model_files import replace_atomically
from harness import signals

__all__ = [
    "KEPT_PREFIX",
    "OutputDir",
    "OutputDirError",
    "PublishError",
    "check_output_dir",
    "json_ready",
    "json_text",
    "machine_description",
    "new_run_id",
    "os_error_text",
    "write_json_atomic",
    "write_text_atomic",
]

STAGING_PREFIX = ".evaluate-run-"
#: The prefix of the folder under $TMPDIR that keeps a run's files its output folder refused.
KEPT_PREFIX = "omr-eval-kept-"


class OutputDirError(ValueError):
    """An output folder that cannot take the run's files; the message is one line."""


class PublishError(RuntimeError):
    """Writing a run's files into its folder failed; the message (one line) says where they are kept.

    Attributes:
        folder: the output folder.
        kept: the folder holding the run's files instead, or None when they could not be
            kept either.
    """

    def __init__(self, message: str, folder: Path, kept: Path | None) -> None:
        super().__init__(message)
        self.folder = folder
        self.kept = kept


def write_text_atomic(filename: str | os.PathLike[str], text: str | bytes) -> None:
    """Write ``text`` to ``filename`` atomically (:func:`agents.model_files.replace_atomically`).

    Args:
        filename: the destination; its folder must exist.
        text: the content (str is UTF-8 encoded).
    """
    data = text.encode() if isinstance(text, str) else text
    replace_atomically(filename, lambda tmp: tmp.write_bytes(data))


def json_ready(value: Any) -> Any:
    """``value`` with NumPy numbers as Python ones, tuples as lists and NaN / inf as None."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def json_text(data: Any) -> str:
    """``data`` as indented JSON text (NaN / inf become null), with a final newline."""
    return json.dumps(json_ready(data), indent=2) + "\n"


def write_json_atomic(filename: str | os.PathLike[str], data: Any) -> None:
    """:func:`write_text_atomic` of ``data`` as indented JSON (NaN / inf become null)."""
    write_text_atomic(filename, json_text(data))


def machine_description() -> str:
    """CPU model, core count, OS and Python version of this machine."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    system = f"{platform.system()} {platform.release()}"
    return f"{cpu}, {os.cpu_count()} cores, {system}, Python {platform.python_version()}"


def new_run_id() -> str:
    """A run's id: UTC time to the second and 6 random hex digits (``20250101T120000Z-1a2b3c``)."""
    return f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{secrets.token_hex(3)}"


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _probe(folder: Path, option: str) -> None:
    """Create and remove a temporary file in ``folder`` (the only sure test of writability)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".evaluate-probe-")
    except OSError as exc:
        raise OutputDirError(f"{option} {str(folder)!r} is not writable ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_dir(out: str | os.PathLike[str], option: str = "--out") -> Path:
    """``out`` as a Path after checking that a run can write its files there.

    Checks: not empty; not an existing non-folder (nor below one); writable (a probe file
    is created in ``out``, or in its nearest existing ancestor when ``out`` does not exist
    yet).  Nothing is created.

    Raises:
        OutputDirError: naming the problem in one line.
    """
    text = os.fspath(out)
    if not text.strip():
        raise OutputDirError(f"{option} must name a folder, got an empty string (use '.' for this folder)")
    path = Path(text)
    existing = _nearest_existing(path.absolute())
    if not existing.is_dir():
        what = "is" if existing == path.absolute() else f"lies below {str(existing)!r}, which is"
        raise OutputDirError(f"{option} {text!r} {what} an existing file, not a folder")
    _probe(existing, option)
    return path


@contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` itself for the block (no lock file is left)."""
    try:
        import fcntl  # POSIX only; elsewhere the swap is unlocked
    except ImportError:
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


@dataclass(frozen=True)
class OutputDir:
    """One run's output folder: checked up front, filled by :meth:`publish`.

    Attributes:
        path: the folder (created by :meth:`publish` when missing).
    """

    path: Path

    @classmethod
    def check(cls, out: str | os.PathLike[str] | OutputDir, option: str = "--out") -> OutputDir:
        """The folder after :func:`check_output_dir` (raises :class:`OutputDirError`); an OutputDir as it is."""
        return out if isinstance(out, OutputDir) else cls(check_output_dir(out, option))

    def publish(self, files: dict[str, bytes], owned: Sequence[str] = ()) -> list[Path]:
        """Put ``files`` ({relative name: content}) into the folder as one run's output.

        Every file is written to a fresh hidden staging folder inside the output folder,
        then, under the folder's lock and without a stop signal taking effect in between
        (:func:`harness.signals.deferred`), moved into place with os.replace; files
        matching an ``owned`` glob (relative, e.g. ``"figures/*.png"``) that this run did
        not write are removed then, so no file of an earlier run is left beside this run's.

        Returns:
            The files written, in the order given.

        Raises:
            PublishError: the folder could not take the files (a full or vanished disk, an
                I/O error); they are written to a new folder under $TMPDIR instead, which
                the message names.
            harness.signals.Interrupted: a stop signal that came during the swap, raised
                once the files are in place (its ``note`` says so).
        """
        try:
            return self._publish(files, owned)
        except OSError as exc:
            raise _kept_elsewhere(self.path, files, exc) from exc

    def _publish(self, files: dict[str, bytes], owned: Sequence[str]) -> list[Path]:
        self.path.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.path))
        try:
            for name, content in files.items():
                (staging / name).parent.mkdir(parents=True, exist_ok=True)
                write_text_atomic(staging / name, content)
            moved = 0
            try:
                with _locked(self.path), signals.deferred():
                    self._remove_stale(set(files), owned)
                    for name in files:
                        (self.path / name).parent.mkdir(parents=True, exist_ok=True)
                        os.replace(staging / name, self.path / name)
                        moved += 1
            except signals.Interrupted as stop:
                if moved == len(files):  # held back until the swap was done
                    stop.note = f"the run's {len(files)} files were written to {self.path} first"
                raise
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return [self.path / name for name in files]

    def _remove_stale(self, keep: set[str], owned: Sequence[str]) -> None:
        for pattern in owned:
            for old in self.path.glob(pattern):
                if old.is_file() and old.relative_to(self.path).as_posix() not in keep:
                    old.unlink()


def os_error_text(exc: OSError) -> str:
    """``"<file>: <reason>"`` of an OSError (``"/out/results.json: No space left on device"``)."""
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{exc.strerror or type(exc).__name__}"


def _kept_elsewhere(folder: Path, files: dict[str, bytes], exc: OSError) -> PublishError:
    """Write ``files`` to a new folder under $TMPDIR; the error that names it."""
    message = f"cannot write the run's files to {str(folder)!r} ({os_error_text(exc)})"
    kept: Path | None = None
    try:
        kept = Path(tempfile.mkdtemp(prefix=KEPT_PREFIX))
        for name, content in files.items():
            (kept / name).parent.mkdir(parents=True, exist_ok=True)
            (kept / name).write_bytes(content)
    except OSError as again:
        if kept is not None:
            shutil.rmtree(kept, ignore_errors=True)
        where = tempfile.gettempdir()
        return PublishError(f"{message}; nor could they be kept in {where} ({os_error_text(again)})", folder, None)
    return PublishError(f"{message}; the {len(files)} files are kept in {kept}", folder, kept)
