"""The command line: user mistakes exit 2 with one line; gait design writes a checked gait."""

import io
import json
import os
import sys

import pytest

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


def test_bad_parameter_file_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text("[body]\nm_T = -1\n")
    assert main(["info", "--params", str(path)]) == 2
    err = capsys.readouterr().err
    assert "m_T" in err and "Traceback" not in err


def test_missing_gait_file_is_a_one_line_error(tmp_path, capsys):
    assert main(["gait", "check", str(tmp_path / "nope.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_gait_design_from_scratch_with_another_step_length(tmp_path, capsys):
    out = tmp_path / "gait.json"
    assert main(["gait", "design", "--step-length", "0.16", "--speed", "0.35",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "verdict: PASS" in text and "IPOPT" in text
    gait = json.loads(out.read_text())
    assert gait["step_length"] == pytest.approx(0.16)
    assert gait["design"]["ipopt_status"] == "Solve_Succeeded"
    assert gait["design"]["wall_time_s"] < 60.0


def test_erg_compare_writes_the_table_figures_and_data(tmp_path, capsys):
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "tight_leg_force.toml"
    assert main(["erg-compare", "--params", str(example), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "max u_v (N)" in out and "<= 9" in out
    for name in ("vlip_force_comparison.png", "mapped_torques_comparison.png",
                 "erg_comparison.json", "erg_comparison.npz"):
        assert (tmp_path / name).stat().st_size > 0
