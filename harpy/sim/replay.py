"""A browser replay of a walk: one self-contained HTML file, offline, drawn by meshcat.

The scene (the robot's visual shapes, the arrows, a tiled ground) is written as meshcat's
own commands, msgpack bytes as its ``static_html`` writes them, straight into the file: no
server and no socket. The frames (``harpy.sim.scene``) go beside them as data, played by a
small player on the page: play, pause, speed and a scrubber in a bar at the bottom, the
overlay (time, step, phase, thrust, normal forces, the push and the fall) at the top left
with the arrows' legend. The view follows the hip, so the robot stays in the middle of the
picture; each DS is shown slowed (``harpy.sim.timeline.DS_PLAYBACK``), marked as such.
"""

from __future__ import annotations

import base64
import html
import io
import json
from importlib import resources
from pathlib import Path

import meshcat
import meshcat.geometry as geometry
import numpy as np
import umsgpack
from meshcat.commands import SetObject, SetProperty
from meshcat.path import Path as ScenePath
from PIL import Image

from harpy.sim.scene import REPLAY_RATE, Scene, build_scene

ARROW_RADIUS = 0.005        # m
HEAD_LENGTH, HEAD_RADIUS = 0.03, 0.012   # m, the arrows' cones
# Arrows are drawn this far in front of the robot (toward the camera, -y): a ground force
# runs along the leg and would be hidden inside it.
ARROW_OFFSET = np.array([0.0, -0.05, 0.0])
CAMERA_DISTANCE = 0.9       # m, in front of the hip (-y), looking along +y at it
GROUND_TILE = 0.1           # m, the ground's light and dark tiles: they show it moving
GROUND_WIDTH = 0.4          # m, along y
BACKGROUND = {"top_color": [0.97, 0.97, 0.97], "bottom_color": [0.75, 0.78, 0.82]}
_Y_TO_Z = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0],
                    [0.0, 0.0, 0.0, 1.0]])  # meshcat cylinders lie along y, Pinocchio's along z


def _hex(rgb) -> str:
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgb)


def _colour(rgb) -> int:
    return int(_hex(rgb)[1:], 16)


def _command(command) -> str:
    """One meshcat command as its static HTML carries it: msgpack, base64."""
    return base64.b64encode(umsgpack.packb(command.lower())).decode("ascii")


def _ground_texture() -> geometry.PngImage:
    image = Image.new("RGB", (2, 1))
    image.putpixel((0, 0), (212, 212, 204))
    image.putpixel((1, 0), (168, 168, 158))
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return geometry.PngImage(buffer.getvalue())


def _scene_commands(scene: Scene) -> list[str]:
    """The objects (placed later, frame by frame), the camera, no grid, no axes."""
    commands = [SetProperty("visible", False, ScenePath(("Grid",))),
                SetProperty("visible", False, ScenePath(("Axes",))),
                SetProperty("position", [0.0, 0.0, CAMERA_DISTANCE],  # y-up camera frame
                            ScenePath(("Cameras", "default", "rotated", "<object>")))]
    commands += [SetProperty(key, value, ScenePath(("Background",)))
                 for key, value in BACKGROUND.items()]
    for shape in scene.shapes:
        mesh = (geometry.Cylinder(shape.length, shape.radius) if shape.kind == "cylinder"
                else geometry.Sphere(shape.radius))
        commands.append(SetObject(mesh, geometry.MeshLambertMaterial(color=_colour(
            shape.colour)), ScenePath(("meshcat", "robot", shape.name))))
    for style in scene.arrow_styles:
        material = geometry.MeshLambertMaterial(color=_colour(style.colour))
        commands += [
            SetObject(geometry.Cylinder(1.0, ARROW_RADIUS), material,
                      ScenePath(("meshcat", "arrows", style.name, "shaft"))),
            SetObject(geometry.Cylinder(HEAD_LENGTH, radiusTop=0.0, radiusBottom=HEAD_RADIUS),
                      material, ScenePath(("meshcat", "arrows", style.name, "head")))]
    length = scene.ground[1] - scene.ground[0]
    texture = geometry.ImageTexture(_ground_texture(), wrap=[1000, 1000],  # three.js repeat
                                    repeat=[length / (2 * GROUND_TILE), 1],
                                    magFilter=1003)  # nearest: sharp tile edges
    commands.append(SetObject(geometry.Box([length, GROUND_WIDTH, 0.01]),
                              geometry.MeshLambertMaterial(map=texture),
                              ScenePath(("meshcat", "ground"))))
    return [_command(command) for command in commands]


def _along_y(directions: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations whose y axis is each of the unit ``directions`` (n, 3): a meshcat
    cylinder turned along it (about its axis it is the same either way)."""
    helper = np.where(np.abs(directions[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    x = np.cross(directions, helper)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, directions, np.cross(x, directions)], axis=2)


def _arrow_placements(start: np.ndarray, vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 4, 4) placements of a unit shaft (scaled to length) and of the cone at its tip;
    an arrow shorter than its cone shrinks the cone, a zero one vanishes."""
    length = np.linalg.norm(vector, axis=1)
    drawn = length > 1e-9
    rotation = np.tile(np.eye(3), (len(length), 1, 1))
    rotation[drawn] = _along_y(vector[drawn] / length[drawn, None])
    direction = rotation[:, :, 1]
    head = np.minimum(length, HEAD_LENGTH)
    shaft_length = np.maximum(length - head, 1e-6)
    shaft, cone = np.tile(np.eye(4), (2, len(length), 1, 1))
    shaft[:, :3, :3] = rotation * np.stack([np.ones_like(length), shaft_length,
                                            np.ones_like(length)], axis=1)[:, None, :]
    shaft[:, :3, 3] = start + 0.5 * shaft_length[:, None] * direction
    cone[:, :3, :3] = rotation * np.maximum(head / HEAD_LENGTH, 1e-6)[:, None, None]
    cone[:, :3, 3] = start + (length - 0.5 * head)[:, None] * direction
    return shaft, cone


def _frames(scene: Scene) -> dict:
    """The page's data: the nodes and, per frame, their 3 x 4 placements in the view's
    frame (x from the hip, z from its median height), the overlay and the legend."""
    view = np.zeros((len(scene.follow_x), 3))
    view[:, 0], view[:, 2] = scene.follow_x, scene.follow_z
    nodes = [f"/meshcat/robot/{shape.name}" for shape in scene.shapes]
    placements = [scene.placements[:, k] @ (_Y_TO_Z if shape.kind == "cylinder" else np.eye(4))
                  for k, shape in enumerate(scene.shapes)]
    for style in scene.arrow_styles:
        start, vector = scene.arrows[style.name][:, 0], scene.arrows[style.name][:, 1]
        placements += _arrow_placements(start + ARROW_OFFSET, vector)
        nodes += [f"/meshcat/arrows/{style.name}/shaft", f"/meshcat/arrows/{style.name}/head"]
    ground = np.tile(np.eye(4), (len(view), 1, 1))
    ground[:, 0, 3], ground[:, 2, 3] = 0.5 * sum(scene.ground), -0.005
    placements.append(ground)
    nodes.append("/meshcat/ground")
    stacked = np.stack(placements, axis=1)[:, :, :3, :].copy()  # (frames, nodes, 3, 4)
    stacked[:, :, :, 3] -= view[:, None, :]
    return {"title": scene.title, "fps": scene.playback.fps, "nodes": nodes,
            "t": np.round(scene.sample_t, 6).tolist(),
            "matrices": np.round(stacked.reshape(len(view), -1), 4).tolist(),
            "overlay": [list(lines) for lines in scene.overlay],
            "legend": [{"colour": _hex(s.colour), "label": html.escape(s.label)}
                       for s in scene.arrow_styles],
            "legend_note": html.escape(scene.legend)}


def _script_data(value) -> str:
    """JSON safe inside a <script> element."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def write_replay(robot, trajectory: dict[str, np.ndarray], summary: dict, path: str | Path,
                 urdf: str | Path | None = None, html_title: str = "harpy walk replay"
                 ) -> Path:
    """Write ``path`` (HTML): the walk of ``trajectory`` and ``summary`` (as ``run_walk``
    returns them), drawn with ``robot``'s visual geometry (or that of ``urdf``)."""
    scene = build_scene(robot, trajectory, summary, REPLAY_RATE, urdf)
    template = resources.files("harpy.sim").joinpath("replay_player.html").read_text()
    bundle = Path(meshcat.viewer_assets_path(), "dist", "main.min.js").read_text()
    page = (template.replace("__TITLE__", html.escape(html_title))
            .replace("__COMMANDS__", _script_data(_scene_commands(scene)))
            .replace("__FRAMES__", _script_data(_frames(scene)))
            .replace("__MESHCAT_JS__", bundle))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page)
    return path
