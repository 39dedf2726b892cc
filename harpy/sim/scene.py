"""A walk as the frames of its playback: where each visual shape of the robot is, the
arrows of thrust, ground forces and push, and the overlay's lines; what the browser replay
(``harpy.sim.replay``) and the video (``harpy.sim.video``) both draw.

Everything comes from the walk's trajectory arrays and summary and the robot's visual
geometry, so a walk on any plant that records them is drawn alike. The view follows the hip
(``follow_x``): the robot stays in the middle of the picture and the ground moves under it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from harpy.dynamics.robot import FEET
from harpy.dynamics.urdf import urdf_text
from harpy.errors import ModelError
from harpy.sim.records import PHASE_DS
from harpy.sim.timeline import Playback, Timeline

ARROW_SCALE = 0.02    # m of arrow per N, for thrust and ground forces alike
PUSH_ARROW = 0.15     # m, the push arrow's length (an impulse has no force to scale by)
GROUND_MARGIN = 1.0   # m of ground before the first and after the last hip position


class FrameRate(NamedTuple):
    """Frames per second of playback, lowered for a long walk to at most ``max_frames``."""

    fps: float
    max_frames: int


REPLAY_RATE = FrameRate(50.0, 30_000)  # the browser's: 10 min of playback at 50 fps
VIDEO_RATE = FrameRate(20.0, 600)      # the GIF's (which counts time in 10 ms): 30 s at 20 fps


@dataclass(frozen=True)
class Shape:
    """One visual shape of the robot: a cylinder along its local z, or a sphere (m)."""

    name: str
    kind: str                           # "cylinder" or "sphere"
    radius: float
    length: float                       # 0 for a sphere
    colour: tuple[float, float, float]  # RGB, 0 to 1


@dataclass(frozen=True)
class ArrowStyle:
    """An arrow of the scene: its name in ``Scene.arrows``, colour (RGB, 0 to 1), label."""

    name: str
    colour: tuple[float, float, float]
    label: str


# The arrows, in colours apart from the legs' (a ground force runs along its leg).
ARROWS = (ArrowStyle("thrust", (0.50, 0.20, 0.75), "thrust"),
          *(ArrowStyle(f"{foot}_force", colour, f"{foot} foot ground force")
            for foot, colour in zip(FEET, ((0.0, 0.60, 0.55), (0.80, 0.05, 0.30)), strict=True)),
          ArrowStyle("push", (0.95, 0.70, 0.0), "push"))


@dataclass(frozen=True)
class Scene:
    """Per frame of ``playback``: the shapes' world placements, the arrows (start and
    vector, m) and the overlay's lines; with the legend of the arrows."""

    playback: Playback
    sample_t: np.ndarray            # (frames,) s, the time of the sample each frame shows
    shapes: tuple[Shape, ...]
    placements: np.ndarray          # (frames, shapes, 4, 4) world placements
    follow_x: np.ndarray            # (frames,) hip x (m), the view's centre
    follow_z: float                 # m, the hip's median height, the view's centre
    arrows: dict[str, np.ndarray]   # name -> (frames, 2, 3): start, vector (m, world)
    arrow_styles: tuple[ArrowStyle, ...]
    overlay: tuple[tuple[str, ...], ...]   # (frames,) lines of text
    ground: tuple[float, float]     # x extent of the ground (m)
    title: str

    @property
    def legend(self) -> str:
        return f"arrows: {ARROW_SCALE * 100:g} cm per N; the push's is {PUSH_ARROW:g} m long"


def visual_model(robot, urdf: str | Path | None = None) -> pin.GeometryModel:
    """The visual geometry of ``robot``: from ``urdf``, else from the file it was loaded
    from, else (a robot built from parameters) from the URDF of its own parameters."""
    if urdf is None and not Path(robot.source).is_file():
        return pin.buildGeomFromUrdfString(robot.model, urdf_text(robot.params),
                                           pin.GeometryType.VISUAL)
    return pin.buildGeomFromUrdf(robot.model, str(urdf or robot.source), pin.GeometryType.VISUAL)


def _shape(item) -> Shape:
    geometry = item.geometry
    colour = tuple(float(c) for c in item.meshColor[:3])
    kind = type(geometry).__name__
    if kind == "Cylinder":
        return Shape(item.name, "cylinder", float(geometry.radius),
                     2.0 * float(geometry.halfLength), colour)
    if kind == "Sphere":
        return Shape(item.name, "sphere", float(geometry.radius), 0.0, colour)
    raise ModelError(f"the replay draws cylinders and spheres; {item.name} is a {kind}")


def _overlay(timeline: Timeline, playback: Playback, trajectory, summary) -> tuple:
    steps = summary["steps_requested"]
    lines = []
    for k, sample in enumerate(playback.sample):
        forces = trajectory["forces"][sample]
        slowdown = playback.slowdown[k]
        if trajectory["phase"][sample] == PHASE_DS:
            phase = f"DS, shown {slowdown:.0f}x slower" if slowdown > 1.5 else "DS"
        else:
            phase = "SS"
        frame = [f"t = {trajectory['t'][sample]:.4f} s   step {trajectory['step'][sample]}"
                 f" (0 to {steps - 1})   {phase if np.isfinite(slowdown) else 'end'}",
                 f"thrust {trajectory['thrust'][sample]:.2f} N",
                 f"normal force: left {forces[1]:.2f} N, right {forces[3]:.2f} N"]
        if timeline.push is not None and timeline.push.active(playback.t[k]):
            frame.append(timeline.push.label)
        if timeline.fall is not None and playback.t[k] >= timeline.fall.t:
            frame.append(timeline.fall.label)
        lines.append(tuple(frame))
    return tuple(lines)


def build_scene(robot, trajectory: dict[str, np.ndarray], summary: dict, rate: FrameRate,
                urdf: str | Path | None = None) -> Scene:
    """The scene of a walk (``trajectory`` and ``summary`` as ``run_walk`` returns them) at
    ``rate``, drawn with ``robot``'s visual geometry (or that of ``urdf``)."""
    model, data = robot.model, robot.model.createData()
    visual = visual_model(robot, urdf)
    visual_data = visual.createData()
    shapes = tuple(_shape(item) for item in visual.geometryObjects)
    timeline = Timeline.of(trajectory, summary)
    playback = timeline.playback(rate.fps)
    if len(playback) > rate.max_frames:
        playback = timeline.playback(rate.fps * rate.max_frames / len(playback))
    q = trajectory["q"]
    thruster, torso_com = model.getFrameId("thruster"), model.getFrameId("torso_com")
    feet = {foot: model.getFrameId(f"{foot}_foot") for foot in FEET}

    frames = len(playback)
    placements = np.empty((frames, len(shapes), 4, 4))
    arrows = {style.name: np.zeros((frames, 2, 3)) for style in ARROWS}
    pushed = (timeline.push.active(playback.t) if timeline.push is not None
              else np.zeros(frames, dtype=bool))
    samples, first = np.unique(playback.sample, return_inverse=True)
    for index, sample in enumerate(samples):
        which = first == index
        configuration = q[sample]
        pin.framesForwardKinematics(model, data, configuration)
        pin.updateGeometryPlacements(model, data, visual, visual_data, configuration)
        placements[which] = [placement.homogeneous for placement in visual_data.oMg]
        frame = data.oMf[thruster]
        arrows["thrust"][which] = (frame.translation, frame.rotation[:, 2]
                                   * trajectory["thrust"][sample] * ARROW_SCALE)
        force = trajectory["forces"][sample]
        for k, (foot, frame_id) in enumerate(feet.items()):
            arrows[f"{foot}_force"][which] = (
                data.oMf[frame_id].translation,
                np.array([force[2 * k], 0.0, force[2 * k + 1]]) * ARROW_SCALE)
        if np.any(pushed[which]):
            active = which & pushed
            dx, dz = timeline.push.direction
            vector = np.array([dx, 0.0, dz]) * PUSH_ARROW
            arrows["push"][active] = (data.oMf[torso_com].translation - vector, vector)

    hip = q[:, robot.index("hip_x")]
    title = (f"harpy walk: {summary['steps_completed']}/{summary['steps_requested']} steps"
             f"{', fell' if summary['fell'] else ''}")
    return Scene(playback=playback, sample_t=trajectory["t"][playback.sample], shapes=shapes,
                 placements=placements, follow_x=hip[playback.sample],
                 follow_z=float(np.median(q[:, robot.index("hip_z")])), arrows=arrows,
                 arrow_styles=ARROWS, overlay=_overlay(timeline, playback, trajectory, summary),
                 ground=(float(hip.min()) - GROUND_MARGIN, float(hip.max()) + GROUND_MARGIN),
                 title=title)
