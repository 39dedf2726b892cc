"""Issue 17: every user mistake is one line on stderr and exit 2, before any work; no run
loses its work or mixes with another; Ctrl-C keeps what was simulated."""

import contextlib
import copy
import io
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harpy.cli import main
from harpy.control.gait import DEFAULT_GAIT as PACKAGED_DEFAULT
from harpy.control.gait import GAITS, GaitFileError
from harpy.errors import InputError, ParameterError
from harpy.params import Parameters
from harpy.sim.outputs import INCOMPLETE, MARKER, OutputFolder

DEFAULT_GAIT = json.loads((GAITS / f"{PACKAGED_DEFAULT}.json").read_text())


def run(argv):
    """main(argv) in-process: (status, stderr lines, stdout)."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        status = main(argv)
    return status, [line for line in err.getvalue().splitlines() if line], out.getvalue()


def assert_one_line_error(argv, match=None):
    status, lines, _ = run(argv)
    assert status == 2, (argv, lines)
    assert len(lines) == 1 and "Traceback" not in lines[0], lines
    assert "error:" in lines[0]
    if match is not None:
        assert match in lines[0], lines[0]
    return lines[0]


def gait_file(path, edit):
    data = copy.deepcopy(DEFAULT_GAIT)
    edit(data)
    path.write_text(json.dumps(data))
    return str(path)


# ----------------------------------------------------------------- the cases of the issue
def _lift_feet(data):
    data["q0"][1] += 0.05  # the hip, and with it both feet, 5 cm up


GAIT_EDITS = {
    "missing field": (lambda d: d.pop("theta_end"), "lacks the field(s) theta_end"),
    "string in q0": (lambda d: d["q0"].__setitem__(2, "x"), "not a number"),
    "ragged Bezier": (lambda d: d["bezier_coefficients"][1].pop(), "ragged"),
    "negative ss_duration": (lambda d: d.update(ss_duration=-0.1), "ss_duration = -0.1"),
    "swapped theta": (lambda d: d.update(theta_start=d["theta_end"],
                                         theta_end=d["theta_start"]), "not below theta_end"),
    "stance middle": (lambda d: d.update(canonical_stance="middle"), "canonical_stance"),
    "speed NaN": (lambda d: d.update(speed=math.nan), "speed = nan"),
    "ds_u of 3 rows": (lambda d: d.update(ds_u=d["ds_u"][:3]), "ds_u of shape (3, 4)"),
    "feet 5 cm up": (_lift_feet, "both feet must be on the ground"),
}


@pytest.mark.parametrize("command", [["walk", "--quiet", "--gait"], ["gait", "check"]],
                         ids=["walk", "gait check"])
@pytest.mark.parametrize("case", GAIT_EDITS)
def test_walk_and_gait_check_refuse_the_same_bad_gaits(tmp_path, command, case):
    edit, match = GAIT_EDITS[case]
    path = gait_file(tmp_path / "gait.json", edit)
    assert_one_line_error([*command, path, *(["--out", str(tmp_path / "o")]
                                            if command[0] == "walk" else [])], match)


def test_a_top_level_list_is_not_a_gait(tmp_path):
    path = tmp_path / "list.json"
    path.write_text("[1, 2]")
    assert_one_line_error(["gait", "check", str(path)], "JSON list")


@pytest.mark.parametrize(("push", "match"), [
    ("", "bad push ''"), ("impulse=0.1,step=1,phase=5", "phase=5 is outside 0 to 1"),
    ("impulse=0.1,step=7,phase=0.5", "not in this walk of 2 step(s)"),
    ("impulse=0.1,step=0.9,phase=0.5", "not a whole number"),
    ("impulse=0.1,at=-1", "not within the walk"), ("impulse=0.1,at=100", "not within the walk"),
])
def test_push_specs_that_never_happen_are_refused(tmp_path, push, match):
    assert_one_line_error(["walk", "--steps", "2", "--push", push, "--out",
                           str(tmp_path / "o")], match)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("toml", "match"), [
    ("[mpc]\nrate = 500\n", "[control] section"),
    ("[control]\nrate = 333.3\n", "whole number of periods"),
    ("[mpc]\ninput_block = 50\n", "longer than mpc.horizon"),
    ("[limits]\nmu_s = 1e9\n", "above 2"),
    ("[limits]\nmu_s = 'a'\n", "a dimensionless number"),
    ("limits = 3\n", "not a section"),
])
def test_parameter_files_are_checked_across_fields(tmp_path, toml, match):
    path = tmp_path / "p.toml"
    path.write_text(toml)
    assert_one_line_error(["info", "--params", str(path)], match)


@pytest.mark.parametrize(("argv", "match"), [
    (["walk", "--seed", "-5", "--initial-noise", "0.5"], "seed = -5"),
    (["walk", "--gait", "/"], "is a directory"),
    (["walk", "--params", "/"], "is a directory"),
    (["walk", "--gait", sys.executable], "not text"),
    (["walk", "--params", sys.executable], "not text"),
    (["walk", "--params", ""], "is a directory"),
    (["walk", "--out", ""], "is empty"),
    (["walk", "--out", "."], "not the current or the parent folder"),
    (["urdf", "--out", ""], "is empty"),
    (["urdf", "--out", os.path.dirname(sys.executable)], "is a folder"),
    (["urdf", "--out", "/proc/x"], "cannot write in /proc"),
    (["gait", "design", "--out", "/proc/x"], "cannot write in /proc"),
    (["gait", "design", "--out", os.path.dirname(sys.executable)], "is a folder"),
    (["gait", "check", "--steps", "0"], "give 1 to 10000 steps"),
    (["gait", "check", "--steps", "1000000000"], "hours to simulate"),
    (["walk", "--steps", "abc"], "invalid int value"),
    (["walk", "--initial-noise", "nan"], "not a finite number"),
])
def test_cli_mistakes_are_one_line(argv, match):
    assert_one_line_error(argv, match)


def test_a_state_that_falls_in_ds_is_a_user_error(tmp_path):
    out = tmp_path / "erg"
    assert_one_line_error(["erg-compare", "--hip-velocity-z", "-50", "--out", str(out)],
                          "falls in double support")
    assert not out.exists() and not list(tmp_path.iterdir())  # no temporary folder left


def test_version_and_help_read_plainly():
    import harpy

    status, _, out = run(["--version"])
    assert status == 0 and out.strip() == f"harpy {harpy.__version__}"
    status, _, out = run(["--help"])
    assert status == 0 and "``" not in out


# ----------------------------------------------------------------- the API
@pytest.mark.parametrize("steps", [0, -1, 10_001, 2.5, True])
def test_walk_options_refuse_impossible_values(steps):
    from harpy.sim.walk import WalkOptions

    with pytest.raises(InputError):
        WalkOptions(steps=steps).validate()


@pytest.mark.parametrize("options", [dict(thrust="1.0"), dict(erg=1), dict(seed=-1),
                                     dict(initial_noise=math.inf)])
def test_walk_options_refuse_wrong_types(options):
    from harpy.sim.walk import WalkOptions

    with pytest.raises(InputError):
        WalkOptions(**options).validate()


def test_the_control_rate_is_one_parameter_read_by_every_controller(robot):
    import harpy
    from harpy.control.ds_mpc import LinearizedMpc
    from harpy.control.gait import load_gait
    from harpy.control.vlip_erg import VlipErgController
    from harpy.sim.hybrid import HybridSimulator

    params = Parameters.from_dict({"control": {"rate": 500.0}})
    slow = harpy.load(params=params)
    gait = load_gait(params=params)
    ss, ds = VlipErgController(slow, gait), LinearizedMpc(slow, gait)
    simulator = HybridSimulator(slow, gait, ss, ds)
    assert simulator.settings.control_period == ss.erg.dt == ds.problem.dt == 1 / 500
    assert simulator.ds_samples == ds.problem.ds_samples == 5
    assert HybridSimulator(robot, gait, VlipErgController(robot, gait)).ds_samples == 10


def test_gait_schema_rejects_bools_and_bad_sections():
    from harpy.control.gait import Gait

    for edit in (lambda d: d["v0"].__setitem__(0, True), lambda d: d.update(params=[1]),
                 lambda d: d.update(design="x"), lambda d: d.update(ds_times=[0.001] * 10),
                 lambda d: d.update(speed=0.5)):
        data = copy.deepcopy(DEFAULT_GAIT)
        edit(data)
        with pytest.raises(GaitFileError):
            Gait.from_json(data)
    assert Gait.from_json(copy.deepcopy(DEFAULT_GAIT)).speed == DEFAULT_GAIT["speed"]


def test_every_upper_bound_has_a_reason():
    import dataclasses

    bounded = [(section.name, f.name, f.metadata["at_most"])
               for section in dataclasses.fields(Parameters)
               for f in dataclasses.fields(section.default_factory) if f.metadata["at_most"]]
    assert {(section, name): bound for section, name, (bound, _) in bounded}[
        ("limits", "mu_s")] == 2.0
    for section, name, (bound, why) in bounded:
        assert len(why) > 20, name
        with pytest.raises(ParameterError, match=f"{section}.{name}"):
            Parameters.from_dict({section: {name: bound * 1.5}})


def test_replay_draws_the_robot_of_its_parameters():
    import harpy
    from harpy.sim.scene import visual_model

    long_femur = harpy.load(params=Parameters.from_dict({"body": {"l_1": 0.24}}))
    lengths = {item.name: 2 * item.geometry.halfLength
               for item in visual_model(long_femur).geometryObjects
               if hasattr(item.geometry, "halfLength")}
    assert lengths["left_femur_0"] == pytest.approx(0.24)


def test_importing_the_figures_leaves_the_matplotlib_backend_alone():
    code = ("import matplotlib; matplotlib.use('svg'); import harpy.sim.figures;"
            " print(matplotlib.get_backend())")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True, timeout=60)
    assert result.stdout.strip() == "svg"


# ----------------------------------------------------------------- outputs and interrupts
def test_run_walk_stopped_keeps_whole_samples_and_says_interrupted(robot):
    from harpy.control.gait import load_gait
    from harpy.sim.walk import WalkOptions, run_walk

    calls = iter(range(10**6))
    result = run_walk(robot, load_gait(), WalkOptions(steps=3),
                      stop=lambda: next(calls) >= 700)
    summary, trajectory = result.summary, result.trajectory
    assert summary["interrupted"] and not summary["fell"] and summary["fall_reason"] is None
    assert 0 < summary["steps_completed"] < 3
    assert len(trajectory["t"]) == 700 == len(trajectory["q"]) == len(trajectory["s"])
    assert "post_impact_error" in summary["legend"]


def test_a_folder_holds_one_whole_run(tmp_path, monkeypatch):
    out = tmp_path / "walk"
    status, lines, stdout = run(["walk", "--steps", "1", "--out", str(out)])
    assert status == 0 and lines == []  # no progress bar, no carriage return, off a terminal
    assert "in MPC tracking scales" in stdout  # the table's legend
    assert "<title>harpy walk replay</title>" in (out / "replay.html").read_text()
    (out / "left_over.png").write_text("an earlier run's file")
    first = (out / "summary.json").read_text()
    assert run(["walk", "--steps", "1", "--quiet", "--no-thrust", "--out", str(out)])[0] == 0
    assert not (out / "left_over.png").exists() and (out / MARKER).exists()
    assert json.loads((out / "summary.json").read_text())["options"]["thrust"] is False
    assert sorted(os.listdir(tmp_path)) == ["walk"]  # no temporary folder or lock left
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask  # not the temporary folder's 0700

    # Ctrl-C while writing: the whole earlier run stays, the partial files are marked.
    import harpy.sim.replay

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(harpy.sim.replay, "write_replay", interrupted)
    status, lines, _ = run(["walk", "--steps", "1", "--quiet", "--out", str(out)])
    assert status == 130 and len(lines) == 1 and "walk.incomplete" in lines[0]
    partial = tmp_path / "walk.incomplete"
    assert (partial / INCOMPLETE).exists() and (partial / "summary.json").exists()
    assert not (partial / "replay.html").exists()
    assert json.loads((out / "summary.json").read_text())["options"]["thrust"] is False
    assert first != (out / "summary.json").read_text()


def test_a_folder_harpy_did_not_write_is_not_replaced(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    assert_one_line_error(["walk", "--out", str(tmp_path)], "did not write")
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_two_runs_into_one_folder_the_second_is_refused(tmp_path):
    out = tmp_path / "walk"
    with OutputFolder(out, "walk"), pytest.raises(InputError, match="another harpy run"):
        OutputFolder(out, "walk").__enter__()
    with OutputFolder(out, "walk") as folder:  # released: the next run may write
        folder.commit()


def _wait_for(condition, timeout):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_ctrl_c_writes_what_was_simulated_and_a_concurrent_run_is_refused(tmp_path):
    out = tmp_path / "walk"
    steps = 2000  # a minute or more at a real-time factor of 20: the signal comes mid-walk
    walk = subprocess.Popen([sys.executable, "-m", "harpy.cli", "walk", "--steps", str(steps),
                             "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: any(p.name.endswith(".partial") for p in tmp_path.iterdir()), 60)
        # The folder is locked from before the simulation starts.
        line = assert_one_line_error(["walk", "--steps", "1", "--out", str(out)],
                                     "another harpy run")
        assert f"pid {walk.pid}" in line
        # Past the set-up (imports, controllers: seconds when other tests share the cores),
        # into the walk.
        time.sleep(8.0)
        walk.send_signal(signal.SIGINT)
        stdout, stderr = walk.communicate(timeout=120)
    finally:
        walk.kill()
    assert walk.returncode == 130, stderr
    lines = stderr.splitlines()
    assert len(lines) == 1 and "interrupted at" in lines[0] and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and not summary["fell"]
    assert summary["steps_completed"] < steps
    with np.load(out / "trajectory.npz") as data:
        assert 0 < data["t"][-1] == pytest.approx(summary["simulated_time_s"])
    assert (out / "replay.html").stat().st_size > 0 and "steps" in stdout


# ----------------------------------------------------------------- the fuzz test
FUZZ = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
NOT_NUMBERS = st.sampled_from(['"x"', "true", "nan", "inf", "-inf", "[1.0]", "{a = 1}"])


@FUZZ
@given(spec=st.one_of(
    st.just(""),
    st.builds("impulse=0.1,step=0,phase={}".format,
              st.floats(allow_nan=False).filter(lambda x: not 0 <= x <= 1)),
    st.builds("impulse=0.1,step={},phase=0.5".format,
              st.integers().filter(lambda k: not 0 <= k < 2)),
    st.builds("impulse=0.1,step={},phase=0.5".format,
              st.floats(0.01, 1.99).filter(lambda x: not x.is_integer())),
    st.builds("force=1,at={}".format, st.floats(allow_nan=False).filter(
        lambda t: not 0 <= t < 2 * (DEFAULT_GAIT["ss_duration"] + DEFAULT_GAIT["ds_duration"])))
    , st.builds("{}=1,at=0.1".format, st.text("abcdefghijklmnopqrstuvwxyz", min_size=1)
                .filter(lambda k: k not in ("impulse", "force", "angle", "at", "step",
                                            "phase", "duration"))),
    st.builds("impulse={},at=0.1".format, st.sampled_from(["x", "nan", "inf", ""])),
    st.builds("impulse=0.1,duration={},at=0.1".format, st.floats(max_value=0)),
))
def test_fuzz_push_specs(tmp_path, spec):
    assert_one_line_error(["walk", "--steps", "2", "--push", spec, "--out", str(tmp_path / "o")])


@FUZZ
@given(option=st.one_of(
    st.tuples(st.just("--steps"), st.integers().filter(lambda n: not 1 <= n <= 10_000).map(str)),
    st.tuples(st.just("--steps"), st.sampled_from(["x", "1.5", "", "1e3"])),
    st.tuples(st.just("--seed"), st.integers(max_value=-1).map(str)),
    st.tuples(st.just("--initial-noise"), st.one_of(
        st.floats(max_value=-1e-9).map(repr), st.sampled_from(["nan", "inf", "x"]))),
    st.tuples(st.just("--mpc"), st.text(min_size=1).filter(lambda m: m not in ("qp", "nmpc")
                                                           and not m.startswith("-"))),
    st.tuples(st.just("--out"), st.sampled_from(["", " ", ".", "..", "/", "/proc/x/y"])),
))
def test_fuzz_walk_options(tmp_path, option):
    argv = ["walk", "--quiet", *option]
    if option[0] != "--out":
        argv += ["--out", str(tmp_path / "o")]
    assert_one_line_error(argv)


FIELDS = [(section.name, f.name) for section in __import__("dataclasses").fields(Parameters)
          for f in __import__("dataclasses").fields(section.default_factory)]


@FUZZ
@given(change=st.one_of(
    st.tuples(st.sampled_from(FIELDS), NOT_NUMBERS),
    st.tuples(st.sampled_from([f for f in FIELDS if f[0] in ("body", "erg", "mpc", "control")]),
              st.floats(max_value=0).map(repr)),
    st.tuples(st.sampled_from(FIELDS).map(lambda f: (f[0], f[1] + "_x")), st.just("1.0")),
    st.tuples(st.just(("limits", "mu_s")), st.floats(2.0001, 1e300).map(repr)),
    st.tuples(st.just(("control", "rate")), st.floats(1.0, 10_000).filter(
        lambda r: not math.isclose(0.01 * r, round(0.01 * r), rel_tol=1e-9)).map(repr)),
    st.tuples(st.just(("mpc", "input_block")), st.integers(11, 10**6).map(str)),
))
def test_fuzz_parameter_files(tmp_path, change):
    (section, name), value = change
    path = tmp_path / "p.toml"
    path.write_text(f"[{section}]\n{name} = {value}\n")
    assert_one_line_error(["info", "--params", str(path)])


ARRAY_FIELDS = ["bezier_coefficients", "q0", "v0", "ds_times", "ds_u", "ds_thrust",
                "ss_times", "ss_q", "ss_v", "ss_u"]
NUMBER_FIELDS = ["theta_start", "theta_end", "step_length", "speed", "ss_duration",
                 "ds_duration"]
JUNK = st.sampled_from([None, "x", True, [], {}, math.nan, math.inf, [[1.0], [1.0, 2.0]]])


@FUZZ
@given(change=st.one_of(
    st.tuples(st.sampled_from(ARRAY_FIELDS + NUMBER_FIELDS + ["params", "format", "version",
                                                              "canonical_stance"]),
              st.just("remove")),
    st.tuples(st.sampled_from(ARRAY_FIELDS + NUMBER_FIELDS), JUNK),
    st.tuples(st.sampled_from(ARRAY_FIELDS), st.integers(1, 3).map(lambda n: ("cut", n))),
    st.tuples(st.sampled_from(["step_length", "ss_duration", "ds_duration", "speed"]),
              st.floats(max_value=0)),
    st.tuples(st.just("canonical_stance"), st.text().filter(lambda s: s != "right")),
    st.tuples(st.just("q0"), st.floats(0.001, 0.2).map(lambda h: ("lift", h))),
))
def test_fuzz_gait_files(tmp_path, change):
    field, value = change

    def edit(data):
        if value == "remove":
            del data[field]
        elif isinstance(value, tuple) and value[0] == "cut":
            data[field] = data[field][:-value[1]]
        elif isinstance(value, tuple) and value[0] == "lift":
            data["q0"][1] += value[1]
        else:
            data[field] = value

    path = gait_file(tmp_path / "gait.json", edit)
    assert_one_line_error(["gait", "check", path])

