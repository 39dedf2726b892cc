"""What a reader of a walk is shown: the replay of a 10-step walk in Chromium (the robot in
view from start to end, the overlay read at a DS instant, the controls on screen), the
replay of a fall, the GIF, the figures' captions and limit lines, the console's lines; and
no network port opened by a walk."""

import html
import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from browser import WINDOW, dom, screenshot
from matplotlib.figure import Figure
from PIL import Image

from harpy.cli import _walk_table, main, parse_push
from harpy.control.gait import load_gait
from harpy.errors import InputError
from harpy.sim.drawing import FigureProcess
from harpy.sim.figures import (
    CAPTIONS_FILE,
    _limit_lines,
    draw_figure,
    drawing_order,
    figure_names,
    write_figures,
)
from harpy.sim.records import PHASE_DS
from harpy.sim.replay import write_replay
from harpy.sim.scene import VIDEO_RATE, build_scene, visual_model
from harpy.sim.timeline import DS_PLAYBACK, FALL_HOLD, IMPULSE_MARK, runs
from harpy.sim.video import write_video
from harpy.sim.walk import WalkOptions, WalkResult, contact_verdict, run_walk


@pytest.fixture(scope="module")
def ten_steps(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "walk"
    assert main(["walk", "--steps", "10", "--quiet", "--out", str(out)]) == 0
    return out, WalkResult.load(out)


def _overlay(page: str) -> str:
    return html.unescape(re.search(r'<pre id="overlay-text">(.*?)</pre>', page, re.S)[1])


def _robot_pixels(url: str, t: float, png) -> np.ndarray:
    """The pixels of the robot at time ``t``: the page with it against the page without."""
    shown = screenshot(f"{url}#t={t}", png)
    hidden = screenshot(f"{url}#t={t}&hide=robot", png)
    return np.abs(shown - hidden).max(axis=2) > 0.1


def test_the_replay_keeps_the_robot_in_view_from_start_to_end(ten_steps, tmp_path):
    out, result = ten_steps
    t = result.trajectory["t"]
    url = f"file://{out / 'replay.html'}"
    for when in (t[0], 0.5 * (t[0] + t[-1]), t[-1]):  # start, middle and end of the walk
        robot = _robot_pixels(url, when, tmp_path / "frame.png")
        rows, columns = np.nonzero(robot)
        assert robot.sum() > 1000, when  # the body and both legs, not a speck
        # Wholly inside the picture, and in its middle third across: the view follows it.
        assert rows.min() > 0 and rows.max() < WINDOW[1] - 1, when
        assert WINDOW[0] / 3 < np.median(columns) < 2 * WINDOW[0] / 3, when


def test_the_overlay_reads_the_step_and_thrust_at_a_ds_instant(ten_steps, tmp_path):
    out, result = ten_steps
    trajectory = result.trajectory
    ds = np.flatnonzero((trajectory["phase"] == PHASE_DS) & (trajectory["step"] == 6))
    asked = trajectory["t"][ds[4]]
    text = _overlay(dom(f"file://{out / 'replay.html'}#t={asked}"))
    shown = float(re.search(r"t = ([0-9.]+) s", text)[1])
    sample = int(np.argmin(np.abs(trajectory["t"] - shown)))
    assert abs(trajectory["t"][sample] - shown) < 6e-5 and abs(shown - asked) < 1.1e-3
    assert trajectory["phase"][sample] == PHASE_DS
    assert "step 6 (0 to 9)" in text and re.search(r"DS, shown \d+x slower", text)
    thrust = trajectory["thrust"][sample]
    assert thrust > 2.0 and f"thrust {thrust:.2f} N" in text  # the thruster at work (3.5 N)
    forces = trajectory["forces"][sample]
    assert f"left {forces[1]:.2f} N, right {forces[3]:.2f} N" in text


def test_the_controls_are_on_screen_without_a_panel(ten_steps, tmp_path):
    out, _ = ten_steps
    url = f"file://{out / 'replay.html'}#t=1.0"
    page = dom(url)
    for control in ('id="play"', 'id="speed"', 'id="scrubber"'):
        assert control in page
    frames = json.loads(re.search(r'<script type="application/json" id="frames">(.*?)</script>',
                                  (out / "replay.html").read_text(), re.S)[1])
    assert f'max="{len(frames["t"]) - 1}"' in page  # the scrubber spans every frame
    picture = screenshot(url, tmp_path / "controls.png")
    bar = picture[-12:]  # the bottom rows: the control bar's dark grey, with the controls
    dark = np.all(np.abs(bar - np.array([40, 40, 48]) / 255) < 0.03, axis=2)
    assert dark.mean() > 0.4 and (bar.min(axis=2) > 0.8).sum() > 200


def test_a_fall_and_its_push_are_marked_in_the_replay(robot, tmp_path):
    result = run_walk(robot, load_gait(), WalkOptions(push=parse_push(
        "impulse=0.4,step=1,phase=0.3")))
    assert result.summary["fell"]
    path = write_replay(robot, result.trajectory, result.summary, tmp_path / "fall.html")
    t = result.trajectory["t"]
    pushed = t[(result.trajectory["step"] == 1) & (result.trajectory["s"] >= 0.3)][0]
    before = _overlay(dom(f"file://{path}#t={pushed - 0.05}"))
    assert "push" not in before and "fell" not in before
    # The fall comes 23 ms after the push, inside the push's mark (IMPULSE_MARK): both show.
    assert t[-1] < pushed + IMPULSE_MARK
    end = _overlay(dom(f"file://{path}#t={t[-1]}"))
    assert "push 0.4 N s" in end
    assert f"fell in step {result.summary['fall_step']}" in end and "end" in end


def test_a_walk_that_falls_before_its_first_ds_has_every_output(robot, tmp_path):
    result = run_walk(robot, load_gait(), WalkOptions(push=parse_push(
        "impulse=0.8,step=0,phase=0.2")))
    summary, trajectory = result.summary, result.trajectory
    assert summary["fell"] and not np.any(trajectory["phase"] == PHASE_DS)
    paths = write_figures(trajectory, summary, robot.params.limits, tmp_path)
    assert len(paths) == 8 and all(path.stat().st_size > 0 for path in paths)
    write_replay(robot, trajectory, summary, tmp_path / "replay.html")
    write_video(build_scene(robot, trajectory, summary, VIDEO_RATE), tmp_path / "walk.gif")
    frame = 1.0 / VIDEO_RATE.fps
    # The fall held at the end: Pillow writes identical frames as one, as long as them all.
    assert abs(_frames(tmp_path / "walk.gif")[1] - trajectory["t"][-1] - FALL_HOLD) <= frame


def test_the_figures_drawn_beside_each_other_are_those_drawn_in_one(robot, tmp_path):
    """``harpy walk`` draws its figures and video in two processes, each taking the next
    figure not yet drawn: each figure once, the same bytes as drawn all in one process, with
    the captions of all, and the video; and again for a second walk's figures, asked once
    the first are drawn."""
    result = run_walk(robot, load_gait(), WalkOptions(steps=1))
    summary, trajectory, limits = result.summary, result.trajectory, robot.params.limits
    whole = write_figures(trajectory, summary, limits, tmp_path / "one")
    scene = build_scene(robot, trajectory, summary, VIDEO_RATE)
    write_video(scene, tmp_path / "one" / "walk.gif")
    with FigureProcess() as figures:
        for out, video in (("drawn", (scene, tmp_path / "drawn" / "walk.gif")),
                           ("again", None)):
            future = figures.write(trajectory, summary, limits, tmp_path / out, video)
            with pytest.raises(RuntimeError, match="still being drawn"):
                figures.write(trajectory, summary, limits, tmp_path / "too soon")
            by_process = future.result()
            drawn = [path for paths in by_process for path in paths]
            assert len(by_process) == 2
            assert len(drawn) == len(whole) + (video is not None) == 8 + (video is not None)
            order = drawing_order(figure_names(trajectory))
            for paths in by_process:  # each takes the next in the drawing order
                taken = [order.index(path.stem) for path in paths if path.suffix == ".png"]
                assert taken == sorted(taken)
            if video is not None:  # the second draws the video first, the first the figures
                assert all(by_process) and by_process[1][0] == video[1]
                assert by_process[0][0].stem == order[0]
                assert video[1].read_bytes() == (tmp_path / "one" / "walk.gif").read_bytes()
            figures_drawn = [path for path in drawn if path.suffix == ".png"]
            assert sorted(path.name for path in figures_drawn) == sorted(
                path.name for path in whole)
            for path in whole:
                assert (tmp_path / out / path.name).read_bytes() == path.read_bytes(), path.name
            assert ((tmp_path / out / CAPTIONS_FILE).read_text()
                    == (tmp_path / "one" / CAPTIONS_FILE).read_text())
    with pytest.raises(InputError, match="no figure vlip_forces for this walk; its figures"
                                         " are joint_angles, "):
        write_figures(trajectory, summary, limits, tmp_path / "bad", ["vlip_forces"])


def _frames(path) -> tuple[list, float, np.ndarray, np.ndarray]:
    """The frame durations of a GIF (ms), their sum (s), its first and last frames (RGB)."""
    with Image.open(path) as gif:
        first = np.asarray(gif.convert("RGB"), dtype=float) / 255
        durations = []
        for k in range(gif.n_frames):
            gif.seek(k)
            durations.append(gif.info["duration"])
        last = np.asarray(gif.convert("RGB"), dtype=float) / 255
    return durations, sum(durations) / 1e3, first, last


def test_the_video_shows_the_robot_for_the_walks_duration(ten_steps, robot):
    out, result = ten_steps
    summary, trajectory = result.summary, result.trajectory
    durations, duration, first, last = _frames(out / "walk.gif")
    # The walk's time at the frame rate, each DS played DS_PLAYBACK s long.
    ds_phases = len(runs(trajectory["phase"] == PHASE_DS))
    period = 1.0 / robot.params.control.rate
    playback = (summary["simulated_time_s"] + period
                + ds_phases * (DS_PLAYBACK - robot.params.double_support.duration)
                + (FALL_HOLD if summary["fell"] else 0.0))
    frame = round(1000 / VIDEO_RATE.fps)  # ms
    assert ds_phases == 10 and all(d % frame == 0 for d in durations)
    assert len(durations) > 0.9 * playback * VIDEO_RATE.fps  # the robot moves in every one
    assert abs(duration - playback) <= 1.0 / VIDEO_RATE.fps
    legs = {tuple(item.meshColor[:3]) for item in visual_model(robot).geometryObjects
            if np.ptp(item.meshColor[:3]) > 0.3}  # the coloured ones: the two legs
    assert len(legs) == 2
    for frame in (first, last):
        for colour in legs:
            assert (np.abs(frame - colour).max(axis=2) < 0.1).sum() > 300


def test_the_figures_are_drawn_most_panels_first(ten_steps, robot):
    """The drawing processes take the figures in ``drawing_order``, by the panels each
    declares (its time to draw): the panels they draw."""
    _, result = ten_steps
    names = figure_names(result.trajectory)
    order = drawing_order(names)
    panels = [len(draw_figure(result.trajectory, result.summary, robot.params.limits,
                              name).axes) for name in order]
    assert sorted(order) == sorted(names) and order[0] == "mapped_torques"
    assert panels == sorted(panels, reverse=True) and panels[0] == 4 and panels[-1] == 1


def test_an_error_in_the_block_stops_the_drawing_before_it_is_left(robot, tmp_path):
    """Leaving the block on an error (a Ctrl-C while writing, say) waits only for the
    figures being drawn: none is taken after, and nothing is written once it is left."""
    result = run_walk(robot, load_gait(), WalkOptions(steps=1))
    with pytest.raises(KeyboardInterrupt), FigureProcess() as figures:
        figures.write(result.trajectory, result.summary, robot.params.limits, tmp_path)
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob("*.png")):  # into the drawing
            assert time.monotonic() < deadline, "no figure drawn"
            time.sleep(0.01)
        raise KeyboardInterrupt
    left = sorted(tmp_path.iterdir())
    time.sleep(1.0)
    assert sorted(tmp_path.iterdir()) == left
    assert len([path for path in left if path.suffix == ".png"]) < 8


def test_every_figure_has_a_caption(ten_steps):
    out, _ = ten_steps
    captions = (out / CAPTIONS_FILE).read_text()
    figures = sorted(path.name for path in out.glob("*.png"))
    assert sorted(re.findall(r"^## (\S+\.png)$", captions, re.M)) == figures
    for block in captions.split("## ")[1:]:
        assert len(block.splitlines()[2]) > 40  # a sentence, not a placeholder


def test_a_limit_far_off_the_data_is_named_not_drawn():
    axis = Figure().subplots()
    torques = np.array([-0.3, 0.2])
    axis.plot([0.0, 1.0], torques)
    assert _limit_lines(axis, torques, (-2.0, 2.0), "torque limit") == [-2.0, 2.0]
    assert axis.get_ylim()[1] < 0.5  # the data fill the axes
    assert axis.get_legend_handles_labels()[1] == ["torque limit (off scale)"]
    near = Figure().subplots()
    near.plot([0.0, 1.0], [1.0, 1.9])
    assert _limit_lines(near, np.array([1.0, 1.9]), (-2.0, 2.0), "limit") == [-2.0]
    assert near.get_ylim()[1] >= 2.0


def test_the_console_lines_read_as_they_should(ten_steps):
    _, result = ten_steps
    summary = result.summary
    step = summary["steps"][0]
    assert step["peak_ss_torque_nm"] <= step["peak_requested_torque_nm"] + 1e-12
    # The design's reserve: DS torques up to 0.8 of the 2 N m limit on the nominal cycle.
    assert step["saturated_samples"] == 0 and 1.2 < step["peak_ds_torque_nm"] < 1.9
    slow = {**summary, "steps": [{**step, "mpc_step_us_median": 548715.0}]}
    table = _walk_table(slow)
    assert "548715" not in table and " 549 " in table and "MPC ms" in table
    assert "SS |u|" in table and "DS |u|" in table and "clipped" in table
    slipped = {**summary, "slip_steps": [2], "steps": [{**step, "slip_m": {
        "left": 1.6e-5, "right": 0.0}}]}
    assert "(up to 0.016 mm)" in contact_verdict(slipped)


def _sockets(pid: int) -> set[str]:
    """The socket inodes that process ``pid`` and its descendants hold."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as stat:
                    parent = int(stat.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(parent, []).append(int(entry))
    inodes, todo = set(), [pid]
    while todo:
        process = todo.pop()
        todo += children.get(process, [])
        try:
            for fd in os.listdir(f"/proc/{process}/fd"):
                link = os.readlink(f"/proc/{process}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    return inodes


def _bound_addresses(inodes: set[str]) -> list[str]:
    """The local addresses of the listening TCP and bound UDP sockets among ``inodes``,
    as /proc/net prints them (hex)."""
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{table}") as lines:
            for line in list(lines)[1:]:
                fields = line.split()
                local, state, inode = fields[1], fields[3], fields[9]
                listening = state == "0A" if table.startswith("tcp") else True
                if inode in inodes and listening:
                    found.append(local.split(":")[0])
    return found


LOOPBACK = ("0100007F", "00000000000000000000000001000000")  # 127.0.0.1, ::1


def test_a_walk_opens_no_port_to_the_network(tmp_path):
    walk = subprocess.Popen([sys.executable, "-m", "harpy.cli", "walk", "--steps", "3",
                             "--quiet", "--out", str(tmp_path / "walk")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seen, polls = [], 0
    try:
        while walk.poll() is None:
            seen += _bound_addresses(_sockets(walk.pid))
            polls += 1
            time.sleep(0.02)
    finally:
        walk.kill()
        walk.communicate()
    assert walk.returncode == 0 and polls > 20
    assert [address for address in seen if address not in LOOPBACK] == []
