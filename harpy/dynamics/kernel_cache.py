"""The kernel cache's files, and the compile job that writes them.

Each compiled library ``NAME_KEY.so`` has a record beside it, ``NAME_KEY.json``: the
library's size and a SHA-256 of its bytes and of the kernel's layout (the shapes and
names of its inputs and outputs). A library is loaded only where its record matches it: a
file cut short (a killed compile, a full disk) would crash the process that maps it, and a
layout that is not the library's would give wrong numbers.

A compile job runs as a process of its own, ``python kernel_cache.py JOB`` (a JSON object),
on a C file that the process starting it wrote into a work folder of the cache, which the
job then owns and removes: it compiles within its time limit (then kills the compiler and
everything the compiler started), moves the library into place and writes its record. It
imports only the standard library, so it starts at once, and it finishes the cache entry
whether or not the process that started it is still there: a walk does not wait for its
compiles when it ends. At most one compiler per core runs on the machine, whichever harpy
processes started them (a lock file per core in the cache folder).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

# How often a job waiting for a free core looks again (s).
SLOT_POLL = 0.05


def record_path(library: Path) -> Path:
    return library.with_suffix(".json")


def digest(library: Path, layout: dict | None) -> str:
    """SHA-256 of the library's bytes followed by its layout (canonical JSON)."""
    hashed = hashlib.sha256(library.read_bytes())
    hashed.update(json.dumps(layout, sort_keys=True).encode())
    return hashed.hexdigest()


def read_record(library: Path) -> dict | None:
    """The record of ``library`` (its ``layout`` is None for a function without one), or
    None where either file is missing or they do not match."""
    try:
        record = json.loads(record_path(library).read_text())
        if (isinstance(record, dict) and record.get("size") == library.stat().st_size
                and record.get("sha256") == digest(library, record.get("layout"))):
            return record
    except (OSError, ValueError):
        pass
    return None


def _write_record(library: Path, layout: dict | None) -> None:
    """Written whole and renamed over the old one: a parallel process may be reading it."""
    record = {"size": library.stat().st_size, "sha256": digest(library, layout),
              "layout": layout}
    with tempfile.NamedTemporaryFile("w", dir=library.parent, suffix=".partial",
                                     delete=False) as partial:
        json.dump(record, partial)
    os.replace(partial.name, record_path(library))


@contextlib.contextmanager
def _compile_slot(folder: Path, slots: int) -> Iterator[None]:
    """Hold one of ``slots`` places to compile in (a locked file each), waiting for one."""
    while True:
        for k in range(slots):
            descriptor = os.open(folder / f".compile-slot-{k}", os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(descriptor)
                continue
            try:
                yield
            finally:
                os.close(descriptor)
            return
        time.sleep(SLOT_POLL)


class CompileError(Exception):
    """Why a compile job did not write its library (the compiler's words, or the time)."""


def _run_compiler(command: list[str], time_limit: float) -> None:
    """Run ``command`` in a process group of its own; CompileError if it fails or takes
    longer than ``time_limit`` s (the whole group is then killed: a ``ccache gcc`` or a
    script leaves nothing running)."""
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          stdin=subprocess.DEVNULL, text=True, process_group=0) as compiler:
        try:
            output, _ = compiler.communicate(timeout=time_limit)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):  # it ended just now
                os.killpg(compiler.pid, signal.SIGKILL)
            compiler.wait()
            raise CompileError(f"it did not finish within {time_limit:g} s") from None
    if compiler.returncode != 0:
        raise CompileError(output.strip() or f"exit status {compiler.returncode}")


def compile_library(source: Path, command: list[str], library: Path, layout: dict | None,
                    time_limit: float, slots: int) -> None:
    """Compile the C file ``source`` with ``command`` (the compiler and its flags) into
    ``library`` and record it, then remove ``source``'s folder; CompileError on a failure.
    A library recorded with the same layout while this job waited for a core is kept."""
    work = source.parent
    try:
        with _compile_slot(library.parent, slots):
            record = read_record(library)
            if record is not None and record["layout"] == layout:
                return
            built = work / library.name
            _run_compiler([*command, str(source), "-o", str(built)], time_limit)
            # Renamed, never written in place: a process that has loaded the old file
            # keeps it mapped.
            os.replace(built, library)
            _write_record(library, layout)  # before the next job waiting looks at it
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(job: dict) -> int:
    """Run the compile ``job`` (``source``, ``command``: the compiler and its flags,
    ``library``, ``layout``, ``time_limit``, ``slots``); exit status 1, and why on standard
    error, where it fails."""
    try:
        compile_library(Path(job["source"]), job["command"], Path(job["library"]),
                        job["layout"], job["time_limit"], job["slots"])
    except (CompileError, OSError) as failure:
        # The process that started this job may be gone: its pipe then reads nothing.
        with contextlib.suppress(OSError):
            print(failure, file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(json.loads(sys.argv[1])))
