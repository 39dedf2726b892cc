"""The command line: user mistakes exit 2 with one line; gait design writes a checked gait."""

import io
import os
import re
import subprocess
import sys

import numpy as np

from harpy.cli import main


def test_info_prints_the_model_and_parameters(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "0.700 kg" in out and "torque_limit" in out and "why:" in out


def test_a_reader_that_stops_early_ends_the_command_quietly(monkeypatch):
    read_end, write_end = os.pipe()
    os.close(read_end)  # as `harpy info | head` does once it has its lines
    closed_pipe = io.TextIOWrapper(io.FileIO(write_end, "w"), write_through=True)
    monkeypatch.setattr(sys, "stdout", closed_pipe)
    assert main(["info"]) == 1  # not a BrokenPipeError traceback
    closed_pipe.write("x" * 100_000)  # stdout now points at /dev/null
    closed_pipe.close()


def test_harpy_walk_starts_drawing_before_the_walk_imports_scipy_optimize(tmp_path):
    """The first drawing process is forked before the walk imports scipy.optimize (a slow
    import, at its first root), so that the two run side by side (harpy.sim.drawing)."""
    code = (
        "import sys\n"
        "from harpy.sim import drawing\n"
        "enter = drawing.FigureProcess.__enter__\n"
        "def noting(self):\n"
        "    print('scipy.optimize' in sys.modules)\n"
        "    return enter(self)\n"
        "drawing.FigureProcess.__enter__ = noting\n"
        "from harpy.cli import main\n"
        f"main(['walk', '--steps', '1', '--quiet', '--out', {str(tmp_path / 'walk')!r}])\n"
        "print('scipy.optimize' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=True)
    lines = done.stdout.splitlines()
    assert lines[0] == "False" and lines[-1] == "True", done.stdout


def test_bad_parameter_file_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text("[body]\nm_T = -1\n")
    assert main(["info", "--params", str(path)]) == 2
    err = capsys.readouterr().err
    assert "m_T" in err and "Traceback" not in err


def test_missing_gait_file_is_a_one_line_error(tmp_path, capsys):
    assert main(["gait", "check", str(tmp_path / "nope.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_gait_design_from_scratch_is_the_packaged_gait(robot, tmp_path, capsys):
    """`harpy gait design` with its default targets solves to the packaged gait, whose
    two-point impact lies in the friction cone with the margin asked, and checks it."""
    from harpy.control.gait import load_gait
    from harpy.control.gait_design import GaitTargets
    from harpy.sim.gait_check import design_impact

    out = tmp_path / "gait.json"
    assert main(["gait", "design", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "verdict: PASS" in text and "IPOPT" in text
    gait, packaged = load_gait(out), load_gait()
    assert gait.design["ipopt_status"] == "Solve_Succeeded"
    np.testing.assert_allclose(gait.bezier.coefficients, packaged.bezier.coefficients,
                               atol=1e-5)
    np.testing.assert_allclose(gait.q0, packaged.q0, atol=1e-6)
    targets = GaitTargets()
    cone = robot.params.limits.mu_s * robot.params.design.friction_fraction
    for impulse in design_impact(robot, gait):  # eq. (3) recomputed outside the NLP
        assert impulse[1] >= targets.impulse_margin - 1e-7  # IPOPT meets bounds to 1e-8
        assert abs(impulse[0]) <= cone * impulse[1] + 1e-7


def test_gait_design_from_a_gait_and_a_library_of_speeds(tmp_path, capsys):
    """`--initial` starts IPOPT at a gait (the packaged one solves back to itself); `harpy
    gait library` designs each speed from its neighbour and checks every member; a walk
    over the library with --no-step-to-step keeps its nominal gait."""
    import json

    from harpy.control.gait import load_gait
    from harpy.control.gait_library import load_walking_gait

    again = tmp_path / "again.json"
    assert main(["gait", "design", "--initial", "thrust", "--out", str(again)]) == 0
    assert "from thrust" in capsys.readouterr().out
    np.testing.assert_allclose(load_gait(again).bezier.coefficients,
                               load_gait("thrust").bezier.coefficients, atol=1e-5)
    out = tmp_path / "library.json"
    assert main(["gait", "library", "--speeds", "0.575", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("PASS") == 2 and "FAIL" not in printed
    library = load_walking_gait(out)
    assert [gait.speed for gait in library.gaits] == [0.55, 0.575]
    assert library.nominal_gait.speed == 0.55
    walk = tmp_path / "walk"
    assert main(["walk", "--gait", str(out), "--steps", "2", "--no-step-to-step",
                 "--ss-thrust", "--quiet", "--no-video", "--out", str(walk)]) == 0
    summary = json.loads((walk / "summary.json").read_text())
    assert summary["options"]["step_to_step"] is False and summary["options"]["ss_thrust"]
    assert {step["gait_speed_mps"] for step in summary["steps"]} == {0.55}


def test_a_library_of_unreadable_speeds_is_one_line(tmp_path, capsys):
    assert main(["gait", "library", "--speeds", "0.5,fast", "--out",
                 str(tmp_path / "l.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--speeds '0.5,fast'" in err[0]
    assert not (tmp_path / "l.json").exists()


def test_erg_compare_writes_the_table_figures_and_data(tmp_path, capsys):
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "tight_leg_force.toml"
    gait = example.parent / "gait_020_inadmissible.json"
    assert main(["erg-compare", "--params", str(example), "--gait", str(gait),
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "max u_v (N)" in out and "<= 9" in out
    assert re.search(r"^steps completed +1 +1 *$", out, re.M)  # a count, not 1.000
    for name in ("vlip_force_comparison.png", "mapped_torques_comparison.png",
                 "erg_comparison.json", "erg_comparison.npz", "figures.md"):
        assert (tmp_path / name).stat().st_size > 0
