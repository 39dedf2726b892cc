"""Output paths of the commands: checked before any work, written whole or marked incomplete.

A folder (``harpy walk --out``, ``harpy erg-compare --out``) is written into a temporary
folder beside it (``.NAME.partial``) and moved into place when every file is written, so
the folder holds one whole run. While a run writes it, the run holds a lock (``flock`` on
``.NAME.lock`` beside the folder): a second run into the same folder is refused at once,
before it computes anything. The operating system releases the lock of a run that dies (a
process the run forks does not hold it), so no stale lock can block the next one, which
also tidies what the dead run left: its files go to ``NAME.incomplete/``. A run that stops
while writing leaves its files in ``NAME.incomplete/`` with a file ``INCOMPLETE`` that says
so; the folder of the last whole run is untouched.

A campaign's folder grows in place instead (``GrowingFolder``), under the same lock: its
writer keeps every file in it whole as rows arrive (``replaced``).

Only an empty folder or one that the same harpy command wrote (it holds the marker file
``.harpy-output``, which names the command) is replaced: ``--out .`` or ``--out
~/Documents`` is refused, not emptied, and a walk does not replace a campaign. A symbolic
link names the folder it points to, which is the one written. Names too long for the file
system once harpy's own suffixes are added, and a folder that cannot be moved (a mount
point) are refused before any work. A disk that fills up while a run writes ends it with
one line (``OutputError``), its files kept as after Ctrl-C.

A file (``harpy gait design --out``, ``harpy urdf --out``) is written to a temporary file
beside it and renamed over it, which the system does atomically: of two runs writing the
same file, the last one's whole file remains, so files need no lock.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO

from harpy.errors import InputError, OutputError

MARKER = ".harpy-output"
INCOMPLETE = "INCOMPLETE"
# The names harpy gives beside an output NAME, as str.format patterns.
LOCK = ".{}.lock"
PARTIAL = ".{}.partial"
OLD = ".{}.old"  # an earlier run's folder, while the new one takes its place
INCOMPLETE_FOLDER = "{}.incomplete"
TEMPORARY_FILE = ".{}.XXXXXXXX.partial"  # mkstemp's name for a file: eight random characters
# The file system stopped taking writes: the run ends with one line, keeping what it wrote.
WRITE_FAULTS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})


def _named(target: object, option: str, beside: Sequence[str]) -> Path:
    """The absolute path of output ``target``, symbolic links followed, or an InputError
    where it names no output of its own or its name, or one of the names harpy writes
    ``beside`` it (patterns), is too long for the file system."""
    if not isinstance(target, str | Path) or not str(target).strip():
        raise InputError(f"{option} {target!r} is empty: name the output path")
    path = Path(target).expanduser()
    if path.name in ("", ".", ".."):
        raise InputError(f"{option} {target}: name an output of its own, not the current or"
                         " the parent folder")
    path = path.absolute().resolve()
    limit, size = _limit(path.parent, "PC_NAME_MAX"), len(os.fsencode(path.name))
    longest = max(beside, key=lambda pattern: len(pattern.format("")), default="{}")
    added = len(longest.format(""))
    if size + added > limit:
        raise InputError(f"{option} {target}: a name of {size} bytes is too long here: harpy"
                         f" writes {longest.format('NAME')} beside it, and this file system"
                         f" takes names of up to {limit} bytes; give a name of at most"
                         f" {limit - added} bytes")
    folders = [len(os.fsencode(part)) for part in path.parent.parts]
    if max(folders) > limit or len(os.fsencode(str(path))) + added >= _limit(
            path.parent, "PC_PATH_MAX"):
        raise InputError(f"{option} {target}: the path is too long for this file system"
                         f" (names of up to {limit} bytes, paths of up to"
                         f" {_limit(path.parent, 'PC_PATH_MAX')}); choose a shorter one")
    return path


# What POSIX file systems usually take, where a folder does not say.
USUAL_LIMITS = {"PC_NAME_MAX": 255, "PC_PATH_MAX": 4096}


def _limit(folder: Path, name: str) -> int:
    """``os.pathconf`` ``name`` (bytes) of the file system ``folder`` is or will be on."""
    while not os.path.isdir(folder) and folder != folder.parent:
        folder = folder.parent
    try:
        return os.pathconf(folder, name)
    except (OSError, ValueError):
        return USUAL_LIMITS[name]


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


def _fault(error: BaseException | None, where: str, kept: str) -> None:
    """OutputError where ``error`` says that the file system stopped taking writes."""
    if isinstance(error, OSError) and error.errno in WRITE_FAULTS:
        raise OutputError(f"{where}: cannot write it ({error.strerror}); {kept}") from None


class OutputFolder:
    """``with OutputFolder(out) as folder:`` write into ``folder.path``, then
    ``folder.commit()``. Leaving the block without commit keeps the files written so far in
    ``NAME.incomplete/``."""

    def __init__(self, target: object, command: str, option: str = "--out"):
        self.target = _named(target, option, (LOCK, PARTIAL, OLD, INCOMPLETE_FOLDER))
        self.command, self.option, self.given = command, option, target
        if self.target.exists():
            _check_replaceable(self.target, f"{option} {target}", command)
        self.parent = _parent_of(self.target, option, target)
        self.path: Path | None = None
        self._lock: int | None = None

    def _beside(self, pattern: str) -> Path:
        return self.parent / pattern.format(self.target.name)

    @property
    def incomplete_path(self) -> Path:
        return self._beside(INCOMPLETE_FOLDER)

    def __enter__(self) -> OutputFolder:
        self._lock, self._lock_path = _lock_folder(self.target, self.option, self.given)
        try:
            self._tidy_after_a_dead_run()
            self._check_movable()
            partial = self._beside(PARTIAL)
            partial.mkdir()
        except BaseException as error:
            _unlock(self._lock, self._lock_path)
            if isinstance(error, OSError):
                raise InputError(f"{self.option} {self.given}: cannot write in {self.parent}"
                                 f" ({error.strerror}); choose a writable place") from None
            raise
        self.path = partial
        return self

    def _tidy_after_a_dead_run(self) -> None:
        """Under the lock, whatever is beside the folder is a dead run's: an earlier whole
        run it was replacing goes back in place, its own files to ``NAME.incomplete/``."""
        old = self._beside(OLD)
        if old.exists():
            if self.target.exists():
                shutil.rmtree(old)
            else:
                old.rename(self.target)
        partial = self._beside(PARTIAL)
        if partial.exists() and self._keep_incomplete(partial) is not None:
            warnings.warn(f"{self.option} {self.given}: a run that was stopped left its files;"
                          f" they are in {self.incomplete_path}/", RuntimeWarning,
                          stacklevel=3)

    def _check_movable(self) -> None:
        """InputError unless the folder can be moved aside at the end, as ``commit`` does
        (a mount point cannot): found out now, before the work."""
        if not self.target.exists():
            return
        old = self._beside(OLD)
        try:
            self.target.rename(old)
        except OSError as error:
            raise InputError(f"{self.option} {self.given} cannot be replaced"
                             f" ({error.strerror}; a mount point?): give a folder inside it,"
                             f" e.g. {self.given}/run") from None
        old.rename(self.target)

    def commit(self) -> Path:
        """Move the finished files into place (replacing an earlier run's folder)."""
        (self.path / MARKER).write_text(_marker_text(self.command))
        old = None
        if self.target.exists():
            old = self._beside(OLD)
            self.target.rename(old)
        self.path.rename(self.target)
        self.path = None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.target

    def __exit__(self, kind, error, trace) -> None:
        try:
            kept = self._keep_incomplete(self.path) if self.path is not None else None
            self.path = None
        finally:
            _unlock(self._lock, self._lock_path)
        _fault(error, f"{self.option} {self.given}",
               (f"the files written so far are in {kept}/, and " if kept else "")
               + f"{self.given} is as it was")

    def _keep_incomplete(self, folder: Path) -> Path | None:
        """``folder``'s files in ``NAME.incomplete/``, marked (where they fit), replacing an
        older one; None for an empty folder, which is removed."""
        if not any(folder.iterdir()):
            folder.rmdir()
            return None
        with contextlib.suppress(OSError):  # a full disk: the folder's name says it all
            (folder / INCOMPLETE).write_text(
                f"harpy {self.command} stopped while writing this folder: files may be"
                " missing or cut short.\n")
        incomplete = self.incomplete_path
        if incomplete.exists():
            shutil.rmtree(incomplete, ignore_errors=True)
        folder.rename(incomplete)
        return incomplete


def _lock_folder(target: Path, option: str, given: object) -> tuple[int, Path]:
    """The held lock of folder ``target`` and its path, or an InputError naming the run that
    holds it."""
    lock_path = target.parent / LOCK.format(target.name)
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
        self.target = _named(target, option, (LOCK,))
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

    def __exit__(self, kind, error, trace) -> None:
        try:
            if self._made and [p.name for p in self.target.iterdir()] == [MARKER]:
                shutil.rmtree(self.target)
        finally:
            _unlock(self._lock, self._lock_path)
        _fault(error, f"{self.option} {self.given}", "what it holds is kept: make room and"
               " go on with --resume")


@contextlib.contextmanager
def replaced(path: Path) -> Iterator[BinaryIO]:
    """``with replaced(path) as file:`` what is written to ``file`` replaces ``path``
    whole once the block ends: through a temporary file beside it, on the disk before it is
    renamed over ``path`` (a crash leaves the old file or the new one, never half of one).
    Nothing replaces ``path`` where the block raises."""
    partial = path.with_name(PARTIAL.format(path.name))
    try:
        with open(partial, "wb") as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


# Descriptors of the locks this process holds: a forked child closes its copies, so that the
# lock is released when this process dies, whatever its children do.
_held: set[int] = set()


def _forget_locks() -> None:
    for descriptor in _held:
        os.close(descriptor)
    _held.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_locks)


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
                _held.add(descriptor)
                return descriptor
        except BaseException:
            os.close(descriptor)
            raise
        os.close(descriptor)


def _unlock(descriptor: int | None, path: Path) -> None:
    if descriptor is not None:
        path.unlink(missing_ok=True)
        _held.discard(descriptor)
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
        self.target = _named(target, option, (TEMPORARY_FILE,))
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
