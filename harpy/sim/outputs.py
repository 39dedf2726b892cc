"""Output paths of the commands: checked before any work, written whole or marked incomplete.

A folder (``harpy walk --out``, ``harpy erg-compare --out``) is written into a temporary
folder beside it and moved into place when every file is written, so the folder holds one
whole run. While a run writes it, the run holds a lock (``flock`` on ``.NAME.lock`` beside
the folder): a second run into the same folder is refused at once, before it computes
anything. The operating system releases the lock of a run that dies, so no stale lock can
block the next one. A run that stops while writing leaves its files in ``NAME.incomplete/``
with a file ``INCOMPLETE`` that says so; the folder of the last whole run is untouched.

A campaign's folder grows in place instead (``GrowingFolder``), under the same lock: its
writer keeps every file in it whole as rows arrive.

Only an empty folder or one that the same harpy command wrote (it holds the marker file
``.harpy-output``, which names the command) is replaced: ``--out .`` or ``--out
~/Documents`` is refused, not emptied, and a walk does not replace a campaign.

A file (``harpy gait design --out``, ``harpy urdf --out``) is written to a temporary file
beside it and renamed over it, which the system does atomically: of two runs writing the
same file, the last one's whole file remains, so files need no lock.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
from pathlib import Path

from harpy.errors import InputError

MARKER = ".harpy-output"
INCOMPLETE = "INCOMPLETE"


def _named(target: object, option: str) -> Path:
    if not isinstance(target, str | Path) or not str(target).strip():
        raise InputError(f"{option} {target!r} is empty: name the output path")
    path = Path(target).expanduser()
    if path.name in ("", ".", ".."):
        raise InputError(f"{option} {target}: name an output of its own, not the current or"
                         " the parent folder")
    return path.absolute()


def _parent_of(path: Path, option: str, target: object) -> Path:
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"{option} {target}: cannot create the folder {parent}"
                         f" ({error.strerror}); choose a writable place") from None
    return parent


def _marker_text(command: str) -> str:
    return f"written by harpy {command}\n"


def _check_replaceable(target: Path, where: str, command: str) -> None:
    """InputError unless ``target`` is a folder that is empty or that harpy ``command``
    wrote (a walk does not replace a campaign's folder, nor a campaign grow in a walk's)."""
    if not target.is_dir():
        raise InputError(f"{where} exists and is not a folder; choose a folder name")
    try:
        entries = {entry.name for entry in target.iterdir()}
    except OSError as error:
        raise InputError(f"{where}: cannot read it ({error.strerror})") from None
    if entries and MARKER not in entries:
        raise InputError(f"{where} holds files that harpy did not write (no {MARKER}"
                         " marker); choose a new or an empty folder")
    marker = target / MARKER
    if MARKER in entries and marker.read_text() != _marker_text(command):
        raise InputError(f"{where} holds the output of another harpy command"
                         f" ({marker.read_text().strip()}); choose another folder")


class OutputFolder:
    """``with OutputFolder(out) as folder:`` write into ``folder.path``, then
    ``folder.commit()``. Leaving the block without commit keeps the files written so far in
    ``NAME.incomplete/``."""

    def __init__(self, target: object, command: str, option: str = "--out"):
        self.target = _named(target, option)
        self.command, self.option, self.given = command, option, target
        if self.target.exists():
            _check_replaceable(self.target, f"{option} {target}", command)
        self.parent = _parent_of(self.target, option, target)
        self.path: Path | None = None
        self._lock: int | None = None


    def __enter__(self) -> OutputFolder:
        self._lock, self._lock_path = _lock_folder(self.target, self.option, self.given)
        self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".partial",
                                          dir=self.parent))
        return self

    def commit(self) -> Path:
        """Move the finished files into place (replacing an earlier run's folder)."""
        (self.path / MARKER).write_text(_marker_text(self.command))
        os.chmod(self.path, 0o777 & ~_umask())  # mkdtemp's 0700 is for the temporary name
        old = None
        if self.target.exists():
            old = self.parent / f"{self.path.name}.old"
            self.target.rename(old)
        self.path.rename(self.target)
        self.path = None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.target

    def __exit__(self, *exc) -> None:
        try:
            if self.path is not None:
                self._keep_incomplete()
        finally:
            _unlock(self._lock, self._lock_path)

    def _keep_incomplete(self) -> None:
        if not any(self.path.iterdir()):
            self.path.rmdir()
            return
        (self.path / INCOMPLETE).write_text(
            f"harpy {self.command} stopped while writing this folder: files may be missing or"
            " cut short.\n")
        incomplete = self.incomplete_path
        if incomplete.exists():
            shutil.rmtree(incomplete, ignore_errors=True)
        self.path.rename(incomplete)
        self.path = None

    @property
    def incomplete_path(self) -> Path:
        return self.parent / f"{self.target.name}.incomplete"


def _lock_folder(target: Path, option: str, given: object) -> tuple[int, Path]:
    """The held lock of folder ``target`` and its path, or an InputError naming the run that
    holds it."""
    lock_path = target.parent / f".{target.name}.lock"
    try:
        return _locked(lock_path), lock_path
    except BlockingIOError:
        owner = _read(lock_path)
        raise InputError(f"{option} {given}: another harpy run{owner} is writing it; wait"
                         " for it to end or choose another folder") from None
    except OSError as error:
        raise InputError(f"{option} {given}: cannot write in {target.parent}"
                         f" ({error.strerror}); choose a writable place") from None


class GrowingFolder:
    """A folder written in place while results arrive (a campaign), for as long as the run
    lasts: ``with GrowingFolder(out, command) as folder:``. It is locked like an
    OutputFolder, made only from nothing, an empty folder or one harpy wrote, and marked
    as harpy's at once; keeping each file valid as it grows is the writer's part. A
    folder it made and that holds nothing but its marker at the end (a run refused before
    it wrote) is removed."""

    def __init__(self, target: object, command: str, option: str = "--out"):
        self.target = _named(target, option)
        self.command, self.option, self.given = command, option, target
        if self.target.exists():
            _check_replaceable(self.target, f"{option} {target}", command)
        _parent_of(self.target, option, target)
        self.path = self.target
        self._lock: int | None = None

    def __enter__(self) -> GrowingFolder:
        self._lock, self._lock_path = _lock_folder(self.target, self.option, self.given)
        self._made = not self.target.exists()
        try:
            self.target.mkdir(exist_ok=True)
            (self.target / MARKER).write_text(_marker_text(self.command))
        except OSError as error:
            _unlock(self._lock, self._lock_path)
            raise InputError(f"{self.option} {self.given}: cannot write it"
                             f" ({error.strerror}); choose a writable place") from None
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self._made and [p.name for p in self.target.iterdir()] == [MARKER]:
                shutil.rmtree(self.target)
        finally:
            _unlock(self._lock, self._lock_path)


def _locked(path: Path) -> int:
    """An open descriptor holding the exclusive lock of ``path`` (BlockingIOError if held).

    The file is removed at unlock; a run that opened it just before then holds a lock on a
    file no longer there, so after locking, check that the path still names that file."""
    while True:
        descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if os.path.exists(path) and os.stat(path).st_ino == os.fstat(descriptor).st_ino:
                os.ftruncate(descriptor, 0)
                os.write(descriptor, str(os.getpid()).encode())
                return descriptor
        except BaseException:
            os.close(descriptor)
            raise
        os.close(descriptor)


def _unlock(descriptor: int | None, path: Path) -> None:
    if descriptor is not None:
        path.unlink(missing_ok=True)
        os.close(descriptor)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _read(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        return ""
    return f" (pid {pid})" if pid.isdigit() else ""


class OutputFile:
    """A file checked now and written later: ``write_text``/``path`` then ``commit()``;
    without commit, nothing replaces the target."""

    def __init__(self, target: object, option: str = "--out"):
        self.target = _named(target, option)
        if self.target.is_dir():
            raise InputError(f"{option} {target} is a folder; give a file name")
        if self.target.exists() and not self.target.is_file():
            raise InputError(f"{option} {target} exists and is not a regular file")
        parent = _parent_of(self.target, option, target)
        try:
            descriptor, name = tempfile.mkstemp(prefix=f".{self.target.name}.",
                                                suffix=".partial", dir=parent)
        except OSError as error:
            raise InputError(f"{option} {target}: cannot write in {parent}"
                             f" ({error.strerror}); choose a writable place") from None
        os.close(descriptor)
        self.path = Path(name)

    def commit(self) -> Path:
        os.chmod(self.path, 0o666 & ~_umask())  # mkstemp's 0600 is for the temporary name
        os.replace(self.path, self.target)
        return self.target

    def discard(self) -> None:
        self.path.unlink(missing_ok=True)
