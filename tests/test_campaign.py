"""Robustness campaigns: the spec and its seeded samples, the plant a sample makes, the same
table from every engine, resume after Ctrl-C, the statistics, and the replay of a sample."""

import contextlib
import io
import json
import math
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import Future
from dataclasses import replace

import numpy as np
import pinocchio as pin
import psutil
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harpy.campaign import campaign as campaign_module
from harpy.campaign import engine as engine_module
from harpy.campaign.campaign import cost_line, run_campaign
from harpy.campaign.engine import run_samples
from harpy.campaign.results import (
    RESULTS_FILE,
    TIMING_COLUMNS,
    Journal,
    PairedDifference,
    Rate,
    done_samples,
    error_samples,
    read_rows,
    rows_table,
)
from harpy.campaign.sample import (
    CampaignRow,
    Outcome,
    SampleSetup,
    nominal_robot,
    run_chunk,
    run_sample,
    variant_gait,
)
from harpy.campaign.spec import FIELDS, Comparison, Variant, load_spec, parse_spec
from harpy.children import worker_start_method
from harpy.cli import main
from harpy.errors import InputError
from harpy.sim.walk import run_walk

# Six samples of two variants, one step each: a small campaign with a comparison, long
# enough to be stopped half way.
TINY = """
[campaign]
samples = 6
seed = 7
steps = 1
impulse_bins = 2

[push]
impulse = { uniform = [0.0, 0.3] }
angle = { choice = [0.0, 180.0] }
step = 0
phase = { uniform = [0.2, 0.8] }

[floor]
mu_s = { uniform = [0.4, 1.0] }
mu_k_ratio = 0.8

[body]
torso_mass_error = { normal = [0.0, 0.03] }
hip_mass_error = 0.0
leg_mass_error = { uniform = [-0.1, 0.1] }
torso_com_x = 0.0
torso_com_z = { uniform = [-0.01, 0.01] }

[initial]
noise = 0.5

[[variant]]
name = "thrust"

[[variant]]
name = "no thrust"
thrust = false

[[comparison]]
better = "thrust"
baseline = "no thrust"
"""


def tiny_spec(text=TINY):
    return parse_spec(text, "the test's tiny campaign")


def table_without_timing(folder):
    return pq.read_table(folder / RESULTS_FILE).drop_columns(list(TIMING_COLUMNS))


def assert_same_table(a, b):
    """Equal tables, column by column, a NaN equal to a NaN (a value never measured)."""
    assert a.schema == b.schema
    for name in a.column_names:
        np.testing.assert_array_equal(a[name].to_numpy(),
                                      b[name].to_numpy(), err_msg=name)


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    folder = tmp_path_factory.mktemp("campaign") / "one"
    result = run_campaign(tiny_spec(), folder, workers=1)
    assert result.summary["complete"] and result.failure is None
    return folder


# ----------------------------------------------------------------- the spec
def test_default_spec_is_a_thousand_paired_samples_and_reads_back():
    """The paper's claim against the design made for zero thrust; the ablation beside it."""
    spec = load_spec()
    assert spec.samples >= 1000 and len(spec.variants) >= 3
    walked = {(v.gait, v.thrust) for v in spec.variants}
    assert {("thrust", True), ("no-thrust", False), ("thrust", False)} <= walked
    names = {v.name: (v.gait, v.thrust) for v in spec.variants}
    assert {(names[c.better], names[c.baseline]) for c in spec.comparisons} >= {
        (("thrust", True), ("no-thrust", False)), (("thrust", True), ("thrust", False))}
    assert parse_spec(spec.to_toml(), "round trip") == spec
    # A TOML literal string: a backslash, quotes and a character outside the BMP, as named.
    named = parse_spec(TINY.replace('"no thrust"', r"""'sans poussée \ "😀"'"""), "names")
    assert parse_spec(named.to_toml(), "round trip") == named


def test_a_sample_is_its_own_seed_whatever_was_drawn_before():
    spec = tiny_spec()
    later = spec.draw(2)
    assert [spec.draw(k) for k in (2, 0, 1, 2)][::3] == [later, later]
    assert spec.draw(1) != later
    assert spec.with_overrides(seed=8).draw(2) != later
    # Changing one distribution leaves every other field's draw as it was.
    other = tiny_spec(TINY.replace("noise = 0.5", "noise = 0.9"))
    changed = {name for name in FIELDS if other.draw(2)[name] != later[name]}
    assert changed == {"initial_noise"}


def test_draws_follow_their_distributions():
    spec = load_spec().with_overrides(samples=400)
    draws = [spec.draw(k) for k in range(400)]
    impulse = np.array([d["push_impulse"] for d in draws])
    assert impulse.min() >= 0.0 and impulse.max() <= 0.25
    assert abs(impulse.mean() - 0.125) < 0.01  # sd of the mean: 0.0036
    assert {d["push_step"] for d in draws} == {1, 2}
    normal = parse_spec(TINY, "t").distributions["torso_mass_error"]
    rng = np.random.default_rng(1)
    values = np.array([normal.draw(rng) for _ in range(4000)])
    assert np.abs(values).max() <= 0.09  # cut at 3 sd
    assert abs(values.std() - 0.03) < 0.002  # a normal cut at 3 sd keeps 98.7% of its sd


# Each mistake: the spec's text edited, and what its one line of error says.
MALFORMED = {
    "not TOML": (("samples = 6", "samples = = 6"), "not valid TOML"),
    "unknown section": (("[push]", "[wind]\nspeed = 3\n[push]"),
                        "unknown section(s) ['wind']"),
    "unknown field": (("phase = {", "anglee = 3\nphase = {"), "unknown field(s) ['anglee']"),
    "reversed range": (("uniform = [0.0, 0.3]", "uniform = [0.3, 0.0]"), "low end 0.3 is above"),
    "unknown distribution": (("{ uniform = [0.0, 0.3] }", "{ beta = [1, 2] }"),
                             "'beta' is not a distribution"),
    "push after the walk": (("step = 0", "step = 1"), "from 0 to 0 (campaign.steps = 1)"),
    "negative mass": (("hip_mass_error = 0.0", "hip_mass_error = -2.0"), "reaches outside"),
    "unknown variant": (('baseline = "no thrust"', 'baseline = "none"'), "is not a variant"),
    "string number": (("mu_k_ratio = 0.8", 'mu_k_ratio = { uniform = ["0.7", 0.9] }'),
                      "not a finite number"),
    "no variant": (("[[variant]]", "[[old_variant]]"), "unknown section(s)"),
    "a step drawn from a range": (("step = 0", "step = { uniform = [0, 0] }"),
                                  "give a whole step"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_a_malformed_spec_is_one_line_and_exit_2(case, tmp_path):
    (old, new), message = MALFORMED[case]
    assert old in TINY
    path = tmp_path / "spec.toml"
    path.write_text(TINY.replace(old, new, 1))
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        status = main(["campaign", "--spec", str(path), "--out", str(tmp_path / "c")])
    lines = err.getvalue().splitlines()
    assert status == 2 and len(lines) == 1, lines
    assert message in lines[0] and "Traceback" not in lines[0]
    assert not (tmp_path / "c").exists()  # refused before any work


def test_a_comparison_that_is_not_a_table_is_named():
    block = '[[comparison]]\nbetter = "thrust"\nbaseline = "no thrust"\n'
    assert block in TINY
    with pytest.raises(InputError, match="write each as a \\[\\[comparison\\]\\] table"):
        parse_spec("comparison = 3\n" + TINY.replace(block, ""), "t")


# ----------------------------------------------------------------- the plant of a sample
def test_the_plant_carries_the_sample_body_and_floor_with_the_same_kinematics():
    robot = nominal_robot()
    setup = SampleSetup.draw(tiny_spec(), 1)
    inputs = {**setup.inputs, "torso_mass_error": 0.1, "hip_mass_error": -0.05,
              "leg_mass_error": 0.02, "torso_com_x": 0.004, "torso_com_z": -0.006}
    plant = replace(setup, inputs=inputs).plant_robot(robot.params)
    body = robot.params.body
    expected = 1.1 * body.m_T + 0.95 * body.m_h + 2 * 1.02 * body.m_k
    assert pin.computeTotalMass(plant.model) == pytest.approx(expected, rel=1e-12)
    assert plant.params.limits.mu_s == inputs["mu_s"] == plant.friction.mu_s
    assert plant.friction.mu_k == pytest.approx(0.8 * inputs["mu_s"], rel=1e-12)
    q = robot.neutral()
    for foot in robot.feet:
        np.testing.assert_allclose(plant.foot_position(q, foot), robot.foot_position(q, foot),
                                   atol=1e-15)
    # The COM moves by the torso's share of the offset, in the torso frame (q_T = 0 here).
    data = plant.model.createData()
    com = pin.centerOfMass(plant.model, data, q)
    nominal = replace(setup, inputs={**inputs, "torso_com_x": 0.0, "torso_com_z": 0.0})
    plain = nominal.plant_robot(robot.params)
    shift = com - pin.centerOfMass(plain.model, plain.model.createData(), q)
    np.testing.assert_allclose(shift[[0, 2]], 1.1 * body.m_T * np.array([0.004, -0.006])
                               / expected, atol=1e-15)


def test_a_sample_without_errors_walks_as_the_nominal_walk():
    robot = nominal_robot()
    setup = SampleSetup.draw(tiny_spec(), 0)
    limits = robot.params.limits
    exact = {**setup.inputs, "torso_mass_error": 0.0, "hip_mass_error": 0.0,
             "leg_mass_error": 0.0, "torso_com_x": 0.0, "torso_com_z": 0.0,
             "mu_s": limits.mu_s, "mu_k": limits.mu_k}
    variant = tiny_spec().variants[0]
    replayed = replace(setup, inputs=exact).walk(variant)
    plain = run_walk(robot, variant_gait(variant.gait), setup.options(variant))
    for key in ("q", "v", "u", "forces"):
        np.testing.assert_allclose(replayed.trajectory[key], plain.trajectory[key],
                                   rtol=0, atol=1e-12)


# ----------------------------------------------------------------- engines and resume
def test_workers_spawned_beside_another_thread_give_the_one_worker_table(one_worker,
                                                                         tmp_path):
    """In a process with other threads (a notebook's) the workers are spawned, not forked
    (harpy.children.worker_start_method): the same rows."""
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        assert worker_start_method() == "spawn"
        run_campaign(tiny_spec(), tmp_path / "spawned", workers=2)
    finally:
        release.set()
        other.join()
    assert_same_table(table_without_timing(tmp_path / "spawned"),
                      table_without_timing(one_worker))


def test_two_workers_and_a_dask_cluster_give_the_one_worker_table(one_worker, tmp_path):
    two = tmp_path / "two"
    run_campaign(tiny_spec(), two, workers=2)
    dask = tmp_path / "dask"
    environ = dict(os.environ)
    run_campaign(tiny_spec(), dask, workers=2, scheduler="local")
    assert dict(os.environ) == environ  # Dask's worker settings stay out of this process
    reference = table_without_timing(one_worker)
    assert reference.num_rows == 12
    assert_same_table(table_without_timing(two), reference)
    assert_same_table(table_without_timing(dask), reference)
    # ... and a row is the walk of its sample, whichever process ran it.
    assert [row.outcome.success for row in run_sample(tiny_spec(), 2)] == \
        [r["success"] for r in reference.to_pylist() if r["sample"] == 2]


def test_resume_after_ctrl_c_gives_the_uninterrupted_table(one_worker, tmp_path):
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(TINY)
    folder = tmp_path / "stopped"
    command = [sys.executable, "-m", "harpy.cli", "campaign", "--spec", str(spec_path),
               "--out", str(folder), "--workers", "1"]
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list((folder / "parts").glob("*.parquet")) and time.monotonic() < deadline:
            assert run.poll() is None, run.communicate()
            time.sleep(0.05)
        run.send_signal(signal.SIGINT)
        _, stderr = run.communicate(timeout=120)
    finally:
        run.kill()
    assert run.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "--resume" in lines[0], stderr
    partial = pq.read_table(folder / RESULTS_FILE)  # a valid table of what finished
    assert 0 < partial.num_rows < 12
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["stopped"] and not summary["complete"]

    # Without --resume the folder is refused; with it, only the rest is walked.
    with pytest.raises(InputError, match="pass --resume"):
        run_campaign(tiny_spec(), folder)
    with pytest.raises(InputError, match="another campaign"):
        run_campaign(tiny_spec().with_overrides(seed=8), folder, resume=True)
    with pytest.raises(InputError, match="no campaign to resume"):
        run_campaign(tiny_spec(), tmp_path / "none", resume=True)
    assert not (tmp_path / "none").exists()  # a refused run leaves no folder behind
    result = run_campaign(tiny_spec(), folder, workers=1, resume=True)
    assert result.finished_now == 6 - partial.num_rows // 2
    assert_same_table(table_without_timing(folder), table_without_timing(one_worker))
    # The rows kept from before the stop are the ones written then, not recomputed.
    kept = pq.read_table(folder / RESULTS_FILE).slice(0, partial.num_rows)
    assert_same_table(kept, partial)


def test_no_command_writes_into_another_command_s_folder(tmp_path):
    walk = tmp_path / "walk"
    walk.mkdir()
    (walk / ".harpy-output").write_text("written by harpy walk\n")
    with pytest.raises(InputError, match="output of another harpy command"):
        run_campaign(tiny_spec(), walk)
    assert sorted(p.name for p in walk.iterdir()) == [".harpy-output"]
    # ... nor a walk into a campaign's (it would replace the folder whole).
    campaign = tmp_path / "campaign"
    campaign.mkdir()
    (campaign / ".harpy-output").write_text("written by harpy campaign\n")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["walk", "--steps", "1", "--out", str(campaign)]) == 2
    assert "output of another harpy command" in err.getvalue()


class _Engine:
    """Runs chunks in this process, keeping what it was given; the worker of a chunk that
    ``lost`` says dies (default: sample 1's)."""

    workers, queue_per_worker = 1, 1

    def __init__(self, lost=lambda indices: 1 in indices):
        self.lost, self.submitted = lost, []

    def submit(self, spec, indices):
        self.submitted.append(indices)
        future = Future()
        if self.lost(indices):
            future.set_exception(RuntimeError("the worker process died"))
        else:
            future.set_result(run_chunk(spec, indices))
        return future

    def wait(self, futures, timeout):
        return {f for f in futures if f.done()}

    def cancel(self, future):
        return future.cancel()

    def close(self):
        pass


def test_a_lost_worker_ends_the_run_with_what_finished_kept(tmp_path):
    spec = tiny_spec()
    journal = Journal(tmp_path)
    # Samples 0 and 1 go first (two per worker); 1 is lost, so 2 is never submitted.
    end = run_samples(_Engine(), spec, range(3), journal, lambda: None, lambda: False)
    assert end.failure is not None and "sample 1 was lost" in end.failure
    assert not end.stopped
    rows = read_rows(tmp_path)
    assert sorted(set(rows["sample"].to_pylist())) == [0]


def test_samples_go_in_chunks_each_journalled_and_counted_as_its_own(tmp_path, monkeypatch):
    monkeypatch.setattr(engine_module, "CHUNKS_PER_WORKER", 1)  # 5 samples: chunks of 2
    spec, engine, advanced = tiny_spec(), _Engine(lost=lambda indices: False), []
    resident_before = psutil.Process().memory_info().rss / 2**20
    end = run_samples(engine, spec, [0, 1, 2, 3, 5], Journal(tmp_path),
                      lambda: advanced.append(1), lambda: False)
    assert engine.submitted == [(0, 1), (2, 3), (5,)] and end.cost.chunk_size == 2
    assert end.finished == len(advanced) == 5 and end.failure is None
    table = read_rows(tmp_path)
    assert sorted(set(table["sample"].to_pylist())) == [0, 1, 2, 3, 5]
    # Each sample's rows are its own whichever chunk walked it.
    alone = rows_table(run_sample(spec, 2)).drop_columns(list(TIMING_COLUMNS))
    mine = table.filter(pc.equal(table["sample"], 2)).drop_columns(list(TIMING_COLUMNS))
    assert_same_table(mine, alone)
    # The cost adds up: the walks are within the workers' busy time, that within the wall.
    cost = end.cost
    assert cost.walk_s == pytest.approx(sum(table["wall_time_s"].to_pylist()), rel=1e-12)
    assert 0.0 < cost.walk_s <= cost.busy_s <= cost.workers * cost.wall_s
    # The chunks ran here: this process's peak, between its resident memory before (psutil)
    # and the most it has ever held (getrusage, which counts the life before its exec too),
    # each within the few hundred kB by which Linux's per-thread memory counters lag (a
    # reading in other units would be 1000 times off).
    most = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    lag = 4.0  # MiB
    assert resident_before - lag <= cost.peak_rss_mib <= most + lag
    report = cost.to_dict(end.finished)
    assert report["samples_per_s"] == pytest.approx(5 / cost.wall_s)
    assert report["walk_s_per_sample"] == pytest.approx(cost.walk_s / 5)
    assert report["sample_overhead_s"] == pytest.approx((cost.busy_s - cost.walk_s) / 5)
    assert cost_line(report).startswith(f"{report['samples_per_s']:.2f} samples/s on 1"
                                        " worker(s), chunks of 2:")


def test_a_lost_chunk_names_its_samples(tmp_path, monkeypatch):
    monkeypatch.setattr(engine_module, "CHUNKS_PER_WORKER", 1)
    end = run_samples(_Engine(), tiny_spec(), [0, 1, 3, 5], Journal(tmp_path), lambda: None,
                      lambda: False)
    assert "samples 0, 1 were lost" in end.failure and end.finished == 0


def test_a_run_that_finishes_nothing_says_so_with_an_empty_table(tmp_path, monkeypatch):
    every_worker_dies = _Engine(lost=lambda indices: True)
    monkeypatch.setattr(campaign_module, "make_engine", lambda workers, scheduler:
                        every_worker_dies)
    result = run_campaign(tiny_spec(), tmp_path / "campaign")
    assert "sample 0 was lost" in result.failure and result.finished_now == 0
    assert result.summary["samples_done"] == 0 and result.summary["run"] is None
    assert pq.read_table(tmp_path / "campaign" / RESULTS_FILE).num_rows == 0


def test_a_walk_that_raised_is_walked_again_by_resume(tmp_path):
    spec = tiny_spec()
    rows = run_sample(spec, 0)
    broken = [replace(row, outcome=Outcome.error(RuntimeError("a bug"), 0.0)) for row in rows]
    journal = Journal(tmp_path)
    journal.add(broken)
    assert done_samples(read_rows(tmp_path), spec) == set()
    assert error_samples(read_rows(tmp_path)) == [0]
    journal.add(rows)  # the resumed walk: its rows win over the error rows
    table = read_rows(tmp_path)
    assert done_samples(table, spec) == {0} and error_samples(table) == []
    assert table["success"].to_pylist() == [row.outcome.success for row in rows]


# ----------------------------------------------------------------- statistics
def _wilson(k, n, z=1.959963984540054):
    """The Wilson score interval, written out."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


@pytest.mark.parametrize(("k", "n"), [(0, 10), (8, 10), (517, 1000), (1000, 1000)])
def test_wilson_interval_is_the_formula(k, n):
    assert Rate(k, n).interval == pytest.approx(_wilson(k, n), abs=1e-12)


def test_mcnemar_is_the_exact_binomial_test_of_the_discordant_pairs():
    pair = PairedDifference("a", "b", both=50, only_better=10, only_baseline=2, neither=38)
    # Two-sided: 2 P(X <= 2), X ~ Binomial(12, 1/2).
    expected = 2 * sum(math.comb(12, j) for j in range(3)) / 2**12
    assert pair.mcnemar_p == pytest.approx(expected, rel=1e-12)
    assert pair.difference == pytest.approx(0.08) and pair.significant()
    assert not pair.significant(tests=2)  # p = 0.039 > 0.05 / 2
    assert not PairedDifference("a", "b", 5, 2, 10, 3).significant()  # the other way


def test_summary_counts_the_table(one_worker):
    summary = json.loads((one_worker / "summary.json").read_text())
    table = pq.read_table(one_worker / RESULTS_FILE).to_pylist()
    for name, variant in summary["variants"].items():
        mine = [r for r in table if r["variant"] == name]
        assert variant["success"]["n"] == len(mine) == 6
        assert variant["success"]["successes"] == sum(r["success"] for r in mine)
        assert sum(b["n"] for b in variant["by_impulse"]) == 6
    pair = summary["comparisons"][0]
    assert pair["pairs"] == 6
    assert pair["both_succeed"] + pair["only_better_succeeds"] + \
        pair["only_baseline_succeeds"] + pair["neither"] == 6
    assert (one_worker / "success_vs_impulse.png").stat().st_size > 0
    assert (one_worker / "success_map.png").stat().st_size > 0


# ----------------------------------------------------------------- replay
def test_harpy_walk_replays_a_sample_with_its_numbers(one_worker, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["walk", "--campaign", str(one_worker), "--sample", "1", "--variant",
                       "no thrust", "--quiet"])
    assert status == 0
    assert "the same outcome as its row" in out.getvalue()
    # A folder of its own beside the campaign's, not ./harpy-output.
    walk = one_worker.with_name(f"{one_worker.name}-sample-1-no-thrust")
    assert f"wrote {walk}/" in out.getvalue() and not (tmp_path / "harpy-output").exists()
    assert (walk / "replay.html").stat().st_size > 0 and (walk / "walk.gif").stat().st_size > 0
    summary = json.loads((walk / "summary.json").read_text())
    row = next(CampaignRow.from_flat(r) for r in
               pq.read_table(one_worker / RESULTS_FILE).to_pylist()
               if r["sample"] == 1 and r["variant"] == "no thrust")
    assert Outcome.from_summary(summary, 1).max_friction_ratio == row.outcome.max_friction_ratio
    assert summary["mu_s"] == row.inputs["mu_s"]  # the summary's floor is the plant's


@pytest.mark.parametrize(("argv", "match"), [
    (["--sample", "1"], "give its folder with --campaign"),
    (["--campaign", "{folder}"], "needs --sample"),
    (["--campaign", "{folder}", "--sample", "6"], "samples 0 to 5"),
    (["--campaign", "{folder}", "--sample", "0", "--variant", "x"], "valid variants"),
    (["--campaign", "{folder}", "--sample", "0", "--push", "impulse=1,at=0"], "drop --push"),
])
def test_replay_mistakes_are_one_line(one_worker, tmp_path, argv, match):
    err = io.StringIO()
    argv = [a.replace("{folder}", str(one_worker)) for a in argv]
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main(["walk", *argv, "--out", str(tmp_path / "w")])
    assert status == 2 and match in err.getvalue() and len(err.getvalue().splitlines()) == 1


@settings(max_examples=200, deadline=None)
@given(names=st.lists(st.text(min_size=1).filter(str.strip), min_size=2, max_size=3,
                      unique=True))
def test_any_variant_names_read_back(names):
    """Every string TOML can hold (control characters, quotes, backslashes, any plane)."""
    spec = tiny_spec()
    spec = replace(spec, variants=tuple(Variant(name, options={"thrust": k % 2 == 0})
                                        for k, name in enumerate(names)),
                   comparisons=(Comparison(names[0], names[1]),))
    assert parse_spec(spec.to_toml(), "round trip") == spec
