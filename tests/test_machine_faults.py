"""Issue 28: the faults a machine makes by itself (killed runs, damaged caches and journals,
odd file systems, stuck compilers) lose nothing and block nothing after them."""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace

import numpy as np
import psutil
import pytest
from test_user_errors import run  # main(argv) in-process

import harpy
from harpy.children import worker_start_method
from harpy.control.gait import load_gait
from harpy.dynamics import kernel, kernel_cache
from harpy.dynamics.robot import CANONICAL_STANCE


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


@pytest.fixture(scope="module")
def compiled_cache(tmp_path_factory):
    """A kernel cache holding the pinned-steps library, compiled and recorded by another
    process."""
    cache = tmp_path_factory.mktemp("cache")
    subprocess.run([sys.executable, "-c", "import harpy; harpy.load().single_support("
                    f"{CANONICAL_STANCE!r}).steps_kernel({STEPS}).wait()"], check=True,
                   env={**os.environ, "XDG_CACHE_HOME": str(cache)})
    return cache


def cached_library(compiled_cache, cache):
    """The pinned-steps library, whole, in the kernel cache under ``cache``."""
    shutil.copytree(compiled_cache / "harpy", cache / "harpy")
    (library,) = (cache / "harpy" / "kernels").glob("pinned_steps_*.so")
    assert kernel_cache.read_record(library) is not None
    return library


def assert_virtual_machines_numbers(made, monkeypatch):
    gait = load_gait()
    inputs = (gait.ss_q[10][2:], gait.ss_v[10][2:], np.full(4, 0.2), np.zeros(2), 0.0,
              5e-4, harpy.load().inertia)
    with monkeypatch.context() as vm:
        vm.setenv("HARPY_KERNELS", "vm")
        interpreted = steps_kernel()
    for a, b in zip(made(*inputs), interpreted(*inputs), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_library_cut_short_is_compiled_again_not_loaded(monkeypatch, tmp_path,
                                                          compiled_cache):
    """Half a library (a compile killed, a disk full) crashed every process that mapped it
    (SIGBUS). It is not loaded: it is compiled anew."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    library = cached_library(compiled_cache, tmp_path)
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
def test_a_layout_that_is_not_its_librarys_is_compiled_again(monkeypatch, tmp_path, damage,
                                                             compiled_cache):
    """Valid JSON, wrong shapes: the walk ran on with wrong numbers. A layout edited after
    its record was written does not match the record; one recorded for another function
    does not fit the library's sizes."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    library = cached_library(compiled_cache, tmp_path)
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


def test_a_walk_does_not_wait_for_its_compiles_when_it_ends(tmp_path):
    """The compiles of a walk's first run on a machine finish the cache on their own (within
    their time limit): a compiler that never returns does not keep the walk from ending."""
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    script, pids = hanging_compiler(bin_)
    cache = tmp_path / "cache"
    env = {**os.environ, "XDG_CACHE_HOME": str(cache), "CC": str(script),
           "HARPY_COMPILE_TIMEOUT": "600"}
    out = tmp_path / "walk"
    started = time.monotonic()
    walk = subprocess.run([sys.executable, "-m", "harpy.cli", "walk", "--steps", "1",
                           "--quiet", "--out", str(out)], env=env, capture_output=True,
                          text=True, timeout=300)
    assert walk.returncode == 0, walk.stderr
    assert time.monotonic() - started < 300 and (out / "summary.json").exists()
    # Still compiling, on their own: the jobs start as the walk ends, their compilers soon
    # after.
    wait_until(lambda: any(alive(pid) for pid in pids_in(pids)), 30, "the compilers to run")
    (bin_ / "stop").write_text("")  # they fail; their jobs end and tidy the cache

    def jobs_running():
        return any(str(cache) in " ".join(process.info["cmdline"] or ())
                   for process in psutil.process_iter(["cmdline"]))

    wait_until(lambda: not jobs_running(), 30, "the compile jobs to end")
    folder = cache / "harpy" / "kernels"
    assert not list(folder.glob("*.so")) and not list(folder.glob(".compile-*/"))


# ----------------------------------------------------------------- killed runs
def children_of(pid):
    return psutil.Process(pid).children(recursive=True)


def is_replay_server(process):
    """The replay's meshcat server, which the replay's rewrite removes (issue 28, item 12)."""
    with contextlib.suppress(psutil.Error):
        return "meshcat" in " ".join(process.cmdline())
    return False


def test_a_killed_walk_takes_its_figure_process_along_and_blocks_nothing(tmp_path):
    out = tmp_path / "walk"
    # No compile jobs (they finish the cache on their own): the walk's own children only.
    env = {**os.environ, "HARPY_KERNELS": "vm"}
    walk = subprocess.Popen([sys.executable, "-m", "harpy.cli", "walk", "--steps", "200",
                             "--quiet", "--out", str(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children = []
    try:
        wait_until(lambda: (tmp_path / ".walk.partial").exists(), 60, "the walk to start")
        # The two drawing processes: the first, and the second it forks once it is ready.
        wait_until(lambda: sum(not is_replay_server(c) for c in children_of(walk.pid)) == 2,
                   30, "the drawing processes")
        time.sleep(1.0)  # into the walk
        children = children_of(walk.pid)
        walk.kill()
        walk.wait(timeout=30)
        # The next run into the folder is not refused, whatever the children still do.
        status, lines, _ = run(["walk", "--steps", "1", "--quiet", "--out", str(out)])
        assert status == 0, lines
        assert sorted(os.listdir(tmp_path)) == ["walk"]  # nothing stale beside it
        figures = [c for c in children if not is_replay_server(c)]
        assert len(figures) == 2
        wait_until(lambda: not any(alive(c.pid) for c in figures), 10,
                   "the figure process to end with its parent")
    finally:
        walk.kill()
        for child in children:
            if is_replay_server(child):
                with contextlib.suppress(psutil.Error):
                    child.kill()


def test_the_next_run_tidies_what_a_dead_run_left(tmp_path):
    """A run killed while it wrote: its files go to NAME.incomplete/, with a warning; one
    killed while it replaced the folder: the earlier whole run goes back in place."""
    from harpy.sim.outputs import INCOMPLETE, MARKER, OutputFolder

    out = tmp_path / "walk"
    with OutputFolder(out, "walk") as folder:
        (folder.path / "summary.json").write_text("the first run")
        folder.commit()
    (tmp_path / ".walk.partial").mkdir()
    (tmp_path / ".walk.partial" / "summary.json").write_text("a killed run")
    with pytest.warns(RuntimeWarning, match="walk.incomplete"), OutputFolder(out, "walk"):
        pass
    assert (tmp_path / "walk.incomplete" / "summary.json").read_text() == "a killed run"
    assert (tmp_path / "walk.incomplete" / INCOMPLETE).exists()
    out.rename(tmp_path / ".walk.old")  # killed between commit's two renames
    with OutputFolder(out, "walk") as folder:
        assert (out / "summary.json").read_text() == "the first run" and (out / MARKER).exists()
    assert sorted(os.listdir(tmp_path)) == ["walk", "walk.incomplete"]


def test_sigterm_stops_a_walk_as_ctrl_c_does(tmp_path):
    out = tmp_path / "walk"
    steps = 2000  # a minute or more at a real-time factor of 20: the signal comes mid-walk
    walk = subprocess.Popen([sys.executable, "-m", "harpy.cli", "walk", "--steps", str(steps),
                             "--quiet", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: (tmp_path / ".walk.partial").exists(), 60, "the walk to start")
        # Past the set-up (imports, controllers: seconds when other tests share the cores),
        # into the walk.
        time.sleep(8.0)
        walk.send_signal(signal.SIGTERM)
        _, stderr = walk.communicate(timeout=120)
    finally:
        walk.kill()
    assert walk.returncode == 130, stderr
    lines = stderr.splitlines()
    assert len(lines) == 1 and "interrupted at" in lines[0], stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and 0 < summary["steps_completed"] < steps


def test_a_killed_campaign_leaves_no_worker_behind(tmp_path):
    """A campaign's main process killed: its worker (forked or spawned) ends too, and the
    resource tracker of a spawned one."""
    env = {**os.environ, "HARPY_KERNELS": "vm"}
    campaign = subprocess.Popen([sys.executable, "-m", "harpy.cli", "campaign", "--samples",
                                 "2", "--workers", "1", "--quiet", "--out",
                                 str(tmp_path / "campaign")], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children = []
    try:
        def workers():
            return [c for c in children_of(campaign.pid)
                    if "resource_tracker" not in " ".join(c.cmdline())]

        wait_until(workers, 60, "the worker")
        time.sleep(1.0)  # walking its sample
        children = children_of(campaign.pid)
        assert len(workers()) == 1
        campaign.kill()
        campaign.wait(timeout=30)
        wait_until(lambda: not any(alive(c.pid) for c in children), 15,
                   "the worker and the resource tracker to end")
    finally:
        campaign.kill()
        for child in children:
            with contextlib.suppress(psutil.Error):
                child.kill()


# ----------------------------------------------------------------- campaign journals
def small_spec(samples, *names):
    """The tests' tiny campaign, of ``samples`` samples walked by the variants ``names``
    (default: the one with thrust), with no comparison."""
    from test_campaign import tiny_spec

    from harpy.campaign.spec import Variant

    return replace(tiny_spec().with_overrides(samples=samples),
                   variants=tuple(Variant(name) for name in names or ["thrust"]),
                   comparisons=())


def test_a_damaged_journal_part_is_walked_again_and_a_damaged_table_named(tmp_path):
    """A part cut short or empty (a disk that failed): its sample, named, is walked again;
    a results.parquet that cannot be read is refused in one line naming it."""
    import pyarrow.parquet as pq
    from test_campaign import assert_same_table, table_without_timing

    from harpy.campaign.campaign import run_campaign
    from harpy.campaign.results import RESULTS_FILE, Journal
    from harpy.campaign.sample import CampaignRow

    spec, folder = small_spec(3), tmp_path / "campaign"
    run_campaign(spec, folder, workers=1)
    complete = table_without_timing(folder)
    # The journal of a run stopped after three samples: sample 0 consolidated, 1 and 2 in
    # parts, which the disk then damaged.
    rows = [CampaignRow.from_flat(r) for r in pq.read_table(folder / RESULTS_FILE).to_pylist()]
    journal = Journal(folder)
    for sample in (1, 2):
        journal.add([row for row in rows if row.sample == sample])
    pq.write_table(pq.read_table(folder / RESULTS_FILE).filter(
        pq.read_table(folder / RESULTS_FILE)["sample"].to_numpy() == 0), folder / RESULTS_FILE)
    one, two = sorted(journal.parts.glob("part-*.parquet"))
    os.truncate(one, one.stat().st_size // 2)
    os.truncate(two, 0)
    with pytest.warns(RuntimeWarning) as warned:
        result = run_campaign(spec, folder, workers=1, resume=True)
    said = sorted(str(w.message) for w in warned if "damaged" in str(w.message))
    assert len(said) == 2 and "sample 1 is walked again" in said[0] and \
        "sample 2 is walked again" in said[1]
    assert result.finished_now == 2
    assert_same_table(table_without_timing(folder), complete)

    results = folder / RESULTS_FILE
    os.truncate(results, results.stat().st_size // 2)
    status, lines, _ = run(["campaign", "--out", str(folder), "--resume"])
    assert status == 2 and len(lines) == 1 and str(results) in lines[0], lines


def test_a_full_disk_stops_a_campaign_keeping_what_finished(monkeypatch, tmp_path):
    import errno

    from harpy.campaign.campaign import run_campaign
    from harpy.campaign.results import Journal, read_rows
    from harpy.errors import OutputError

    add = Journal.add

    def fills_up(journal, rows):
        if rows[0].sample > 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        add(journal, rows)

    monkeypatch.setattr(Journal, "add", fills_up)
    folder = tmp_path / "campaign"
    with pytest.raises(OutputError, match=r"No space left on device.*--resume"):
        run_campaign(small_spec(2), folder, workers=1)
    assert sorted(set(read_rows(folder)["sample"].to_pylist())) == [0]


@pytest.mark.filterwarnings("ignore:Glyph")  # matplotlib draws no control characters
def test_a_campaign_named_with_control_characters_reads_back(tmp_path):
    from harpy.campaign.campaign import folder_spec, run_campaign

    spec = small_spec(1, "thrust\u007f", "a\x00b\u2028c\\\"")
    folder = tmp_path / "campaign"
    run_campaign(spec, folder, workers=1)
    assert folder_spec(folder) == spec
    assert run_campaign(spec, folder, workers=1, resume=True).finished_now == 0


def test_a_campaign_that_would_not_read_back_is_refused_before_it_starts(tmp_path):
    from harpy.campaign.campaign import run_campaign

    spec = small_spec(1, "\u2028")  # blank: the reader asks for a name
    with pytest.raises(harpy.InputError, match="needs a name"):
        run_campaign(spec, tmp_path / "campaign", workers=1)
    assert not (tmp_path / "campaign").exists()


# ----------------------------------------------------------------- output folders
def test_out_a_symbolic_link_writes_the_folder_it_points_to(tmp_path):
    real, link = tmp_path / "real", tmp_path / "link"
    real.mkdir()
    link.symlink_to(real)
    for _ in range(2):  # made, then replaced
        status, lines, _ = run(["walk", "--steps", "1", "--quiet", "--out", str(link)])
        assert status == 0, lines
        assert link.is_symlink() and link.resolve() == real
        assert (real / "summary.json").exists()
        assert sorted(os.listdir(tmp_path)) == ["link", "real"]


def test_names_too_long_with_harpys_suffixes_are_refused_before_any_work(tmp_path):
    from harpy.sim.outputs import OutputFolder

    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    longest = limit - len("{}.incomplete".format(""))
    with OutputFolder(tmp_path / ("a" * longest), "walk") as folder:
        (folder.path / "data").write_text("x")
        folder.commit()
    for size in (longest + 1, 300):
        status, lines, _ = run(["walk", "--steps", "1", "--out", str(tmp_path / ("b" * size))])
        assert status == 2 and len(lines) == 1, lines
        assert f"at most {longest} bytes" in lines[0]
    for out in (tmp_path / ("c" * 300) / "walk", tmp_path.joinpath(*["d" * 200] * 25, "walk")):
        status, lines, _ = run(["walk", "--steps", "1", "--out", str(out)])
        assert status == 2 and len(lines) == 1 and "path is too long" in lines[0], lines
    assert os.listdir(tmp_path) == ["a" * longest]  # no lock or folder left


@pytest.fixture
def tmpfs(tmp_path):
    """A small file system of its own (root only), unmounted afterwards."""
    point = tmp_path / "mount"
    point.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(point)],
                             capture_output=True)
    if mounted.returncode != 0:
        pytest.skip("cannot mount a file system here (not root)")
    yield point
    subprocess.run(["umount", "-l", str(point)], check=True)


def test_out_a_mount_point_is_refused_before_any_work(tmpfs):
    status, lines, _ = run(["walk", "--steps", "1", "--out", str(tmpfs)])
    assert status == 2 and len(lines) == 1 and "cannot be replaced" in lines[0], lines
    assert os.listdir(tmpfs) == [] and sorted(os.listdir(tmpfs.parent)) == ["mount"]


def test_a_full_disk_ends_a_walk_in_one_line_keeping_the_last_whole_run(tmpfs):
    out = tmpfs / "walk"
    filler = tmpfs / "filler"
    with open(filler, "wb") as file:  # all but 64 kB: the trajectory does not fit
        file.write(b"\0" * (os.statvfs(tmpfs).f_bavail * os.statvfs(tmpfs).f_frsize - 65536))
    status, lines, _ = run(["walk", "--steps", "1", "--quiet", "--out", str(out)])
    assert status == 1 and len(lines) == 1, lines
    assert "No space left on device" in lines[0] and "Traceback" not in lines[0]
    assert sorted(os.listdir(tmpfs)) == ["filler", "walk.incomplete"]  # no lock, no partial
    filler.unlink()
    assert run(["walk", "--steps", "1", "--quiet", "--out", str(out)])[0] == 0
    assert sorted(os.listdir(tmpfs)) == ["walk", "walk.incomplete"]


# ----------------------------------------------------------------- settings and addresses
@pytest.mark.parametrize("scheduler", ["bogus", "tcp://127.0.0.1", "http://host:8786",
                                       "tcp://:8786", "tcp://127.0.0.1:99999"])
def test_a_scheduler_address_that_is_none_is_refused_leaving_nothing(tmp_path, scheduler):
    out = tmp_path / "campaign"
    status, lines, _ = run(["campaign", "--samples", "1", "--scheduler", scheduler,
                            "--out", str(out)])
    assert status == 2 and len(lines) == 1 and "not a scheduler's address" in lines[0], lines
    assert os.listdir(tmp_path) == []


def test_a_scheduler_that_does_not_answer_is_refused_leaving_nothing(monkeypatch, tmp_path):
    from harpy.campaign import engine
    from harpy.campaign.campaign import run_campaign

    monkeypatch.setattr(engine, "SCHEDULER_TIMEOUT", 1.0)
    out = tmp_path / "campaign"
    with pytest.raises(harpy.InputError, match="cannot reach it"):
        run_campaign(small_spec(1), out, scheduler="tcp://127.0.0.1:1")
    assert os.listdir(tmp_path) == []  # a retry with a local pool is a new campaign


@pytest.mark.parametrize("command", [
    ["walk", "--steps", "1"], ["campaign", "--samples", "1"], ["gait", "check"],
    ["gait", "design", "--out", "{tmp}/gait.json"], ["erg-compare"], ["info"], ["urdf"]],
    ids=lambda command: " ".join(command[:2]))
@pytest.mark.parametrize(("variable", "value"), [("HARPY_KERNELS", "bogus"),
                                                 ("HARPY_COMPILE_TIMEOUT", "-1")])
def test_every_command_refuses_bad_kernel_settings_before_any_work(monkeypatch, tmp_path,
                                                                   command, variable, value):
    monkeypatch.setenv(variable, value)
    monkeypatch.chdir(tmp_path)
    argv = [arg.replace("{tmp}", str(tmp_path)) for arg in command]
    status, lines, stdout = run(argv)
    assert status == 2 and len(lines) == 1 and variable in lines[0], lines
    assert stdout == "" and os.listdir(tmp_path) == []


def test_workers_are_forked_from_a_process_of_one_thread_and_spawned_beside_others():
    alone = subprocess.run([sys.executable, "-c", "from harpy.children import"
                            " worker_start_method; print(worker_start_method())"],
                           capture_output=True, text=True, check=True)
    assert alone.stdout.strip() == "fork"
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        assert worker_start_method() == "spawn"  # a fork would copy its locks as they are
    finally:
        release.set()
        other.join()
