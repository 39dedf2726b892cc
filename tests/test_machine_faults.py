"""Issue 28: the faults a machine makes by itself (killed runs, damaged caches and journals,
odd file systems, stuck compilers) lose nothing and block nothing after them."""

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

import harpy
from harpy.cli import main
from harpy.control.gait import load_gait
from harpy.dynamics import kernel, kernel_cache
from harpy.dynamics.robot import CANONICAL_STANCE


def run(argv):
    """main(argv) in-process: (status, stderr lines, stdout)."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        status = main(argv)
    return status, [line for line in err.getvalue().splitlines() if line], out.getvalue()


def wait_until(condition, timeout, what):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def alive(pid):
    """A process that runs (a zombie has ended)."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


# ----------------------------------------------------------------- the kernel cache
STEPS = 2  # the pinned-steps kernel these tests make


def steps_kernel():
    return harpy.load().single_support(CANONICAL_STANCE).steps_kernel(STEPS)


def cached_library(cache):
    """The pinned-steps library, compiled and recorded by another process."""
    subprocess.run([sys.executable, "-c", "import harpy; harpy.load().single_support("
                    f"{CANONICAL_STANCE!r}).steps_kernel({STEPS}).wait()"], check=True,
                   env=os.environ)
    (library,) = (cache / "harpy" / "kernels").glob("pinned_steps_*.so")
    return library


def assert_virtual_machines_numbers(made, monkeypatch):
    gait = load_gait()
    inputs = (gait.ss_q[10][2:], gait.ss_v[10][2:], np.full(4, 0.2), np.zeros(2), 5e-4)
    with monkeypatch.context() as vm:
        vm.setenv("HARPY_KERNELS", "vm")
        interpreted = steps_kernel()
    for a, b in zip(made(*inputs), interpreted(*inputs), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_library_cut_short_is_compiled_again_not_loaded(monkeypatch, tmp_path):
    """Half a library (a compile killed, a disk full) crashed every process that mapped it
    (SIGBUS). It is not loaded: it is compiled anew."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    library = cached_library(tmp_path)
    whole = library.stat().st_size
    os.truncate(library, whole // 2)
    # In a process of its own: mapping the cut file would kill this one.
    loads = subprocess.run([sys.executable, "-c", "import harpy; k = harpy.load()"
                            f".single_support({CANONICAL_STANCE!r}).steps_kernel({STEPS});"
                            " assert not k.compiled; assert k.wait().compiled"],
                           env=os.environ, capture_output=True, text=True)
    assert loads.returncode == 0, loads.stderr
    assert library.stat().st_size == whole and kernel_cache.read_record(library) is not None
    again = steps_kernel()
    assert again.compiled
    assert_virtual_machines_numbers(again, monkeypatch)


@pytest.mark.parametrize("damage", ["shapes swapped", "shapes resized, record rewritten"])
def test_a_layout_that_is_not_its_librarys_is_compiled_again(monkeypatch, tmp_path, damage):
    """Valid JSON, wrong shapes: the walk ran on with wrong numbers. A layout edited after
    its record was written does not match the record; one recorded for another function
    does not fit the library's sizes."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    library = cached_library(tmp_path)
    path = kernel_cache.record_path(library)
    record = json.loads(path.read_text())
    shapes = record["layout"]["shapes"]
    if damage == "shapes swapped":  # the same total size, the outputs in other places
        shapes[0], shapes[-1] = shapes[-1], shapes[0]
        assert shapes[0] != shapes[-1]
    else:
        shapes[-1][0] -= 1
        record["sha256"] = kernel_cache.digest(library, record["layout"])
    path.write_text(json.dumps(record))
    made = steps_kernel()
    assert not made.compiled and made.wait().compiled
    assert json.loads(path.read_text())["layout"]["shapes"] != shapes
    assert_virtual_machines_numbers(made, monkeypatch)


def hanging_compiler(folder):
    """A "compiler" that never returns (until ``stop`` exists), noting each pid it runs as."""
    script = folder / "hang.sh"
    script.write_text(f"#!/bin/sh\necho $$ >> {folder}/pids\n"
                      f"while [ ! -e {folder}/stop ]; do sleep 0.1; done\nexit 1\n")
    script.chmod(0o755)
    return script, folder / "pids"


def pids_in(path):
    return [int(line) for line in path.read_text().split()] if path.exists() else []


def test_a_compiler_that_never_returns_is_stopped_at_the_time_limit(monkeypatch, tmp_path):
    cache, bin_ = tmp_path / "cache", tmp_path / "bin"
    bin_.mkdir()
    script, pids = hanging_compiler(bin_)
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    monkeypatch.setenv("CC", str(script))
    monkeypatch.setenv("HARPY_COMPILE_TIMEOUT", "1")
    made = steps_kernel()
    with pytest.warns(RuntimeWarning, match="did not finish within 1 s"):
        made.wait()
    assert not made.compiled
    (pid,) = pids_in(pids)
    wait_until(lambda: not alive(pid), 10, "the compiler to be killed")
    folder = cache / "harpy" / "kernels"
    assert not list(folder.glob("*.so")) and not list(folder.glob(".compile-*/"))


def test_unusable_kernel_settings_are_refused(monkeypatch):
    for value in ("0", "-3", "nan", "inf", "soon"):
        monkeypatch.setenv("HARPY_COMPILE_TIMEOUT", value)
        with pytest.raises(harpy.InputError, match="HARPY_COMPILE_TIMEOUT"):
            kernel.check_settings()
    monkeypatch.setenv("HARPY_COMPILE_TIMEOUT", "0.5")
    assert kernel.compile_timeout() == 0.5
