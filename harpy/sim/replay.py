"""A browser replay of a walk: meshcat scene, exported as one self-contained HTML file.

The robot is drawn from the URDF's visual geometry (Pinocchio's geometry model: cylinders
and spheres), with the ground, an arrow along the torso for the thrust (length
proportional to it) and an arrow per foot for the contact force, animated over the walk
at ``fps`` frames per second of simulated time. Only transforms are recorded per frame.

meshcat's ``static_html`` embeds the three.js bundle, so the file opens offline; building
it needs the local meshcat server that ``meshcat.Visualizer()`` starts (on this machine's
loopback), which is closed afterwards.
"""

from __future__ import annotations

import contextlib
import io
import threading
from pathlib import Path

import meshcat
import meshcat.geometry as geometry
import meshcat.transformations as tf
import numpy as np
import pinocchio as pin
from meshcat.servers.zmqserver import start_zmq_server_as_subprocess

from harpy.dynamics.urdf import urdf_text
from harpy.errors import HarpyError, ModelError

ARROW_RADIUS = 0.007        # m
# Arrows are drawn this far in front of the robot (toward the camera, -y): a ground force
# runs along the leg and would be hidden inside it.
ARROW_OFFSET = np.array([0.0, -0.05, 0.0])
FORCE_SCALE = 0.02          # m of arrow per N of contact force
THRUST_SCALE = 0.03         # m of arrow per N of thrust
# Camera 1.3 m to the side of the hip, looking along +y (meshcat's camera frame is y-up).
CAMERA_OFFSET = (0.0, 0.05, 1.3)
CAMERA_HEIGHT = 0.3         # m, the point the camera follows
_Y_TO_Z = tf.rotation_matrix(np.pi / 2, [1, 0, 0])  # meshcat cylinders lie along y


def _colour(rgba) -> int:
    r, g, b = (round(255 * c) for c in rgba[:3])
    return (r << 16) | (g << 8) | b


def _arrow(start: np.ndarray, vector: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """Placement and scale that turn a unit-length cylinder (along y) into an arrow from
    ``start`` along ``vector``; meshcat animates the scale as its own property."""
    length = float(np.linalg.norm(vector))
    if length < 1e-9:
        return tf.translation_matrix(start), [1.0, 1e-6, 1.0]
    direction = vector / length
    axis = np.cross([0.0, 1.0, 0.0], direction)
    angle = np.arccos(np.clip(direction[1], -1.0, 1.0))
    rotation = (tf.rotation_matrix(angle, axis) if np.linalg.norm(axis) > 1e-12
                else (np.eye(4) if direction[1] > 0 else tf.rotation_matrix(np.pi, [1, 0, 0])))
    return tf.translation_matrix(start + 0.5 * vector) @ rotation, [1.0, length, 1.0]


def _set_arrow(node, start: np.ndarray, vector: np.ndarray) -> None:
    placement, scale = _arrow(start, vector)
    node.set_transform(placement)
    node.set_property("scale", "vector3", scale)


def visual_model(robot, urdf: str | Path | None = None) -> pin.GeometryModel:
    """The visual geometry of ``robot``: from ``urdf``, else from the file it was loaded
    from, else (a robot built from parameters) from the URDF of its own parameters."""
    if urdf is None and not Path(robot.source).is_file():
        return pin.buildGeomFromUrdfString(robot.model, urdf_text(robot.params),
                                           pin.GeometryType.VISUAL)
    return pin.buildGeomFromUrdf(robot.model, str(urdf or robot.source), pin.GeometryType.VISUAL)


class ReplayViewer:
    """The meshcat server a replay is built with, started in the background (it takes
    about half a second) while the caller does something else; ``get()`` waits for it (at
    most ``timeout`` s) and connects. Leaving the ``with`` block closes the server."""

    def __init__(self, timeout: float = 60.0):
        self.timeout = timeout

    def __enter__(self) -> ReplayViewer:
        self._server: tuple | None = None  # (process, zmq url, web url)
        self._failure: BaseException | None = None
        self._thread = threading.Thread(target=self._start, daemon=True)
        self._thread.start()
        return self

    def _start(self) -> None:
        try:
            self._server = start_zmq_server_as_subprocess()
        except BaseException as failure:  # re-raised by get(), in the caller's thread
            self._failure = failure

    def get(self) -> meshcat.Visualizer:
        self._thread.join(self.timeout)
        if self._failure is not None:
            raise self._failure
        if self._server is None:
            raise HarpyError(f"meshcat's server did not start within {self.timeout:g} s;"
                              " the replay needs it (it runs on this machine's loopback)")
        # Here, not in the thread: meshcat prints its URL, which must not take the
        # process's stdout from under anyone else.
        with contextlib.redirect_stdout(io.StringIO()):
            return meshcat.Visualizer(zmq_url=self._server[1])

    def __exit__(self, *exc) -> None:
        self._thread.join(self.timeout)
        if self._server is not None:
            self._server[0].kill()
            self._server[0].wait()


def write_replay(robot, trajectory: dict[str, np.ndarray], path: str | Path, fps: float = 100.0,
                 urdf: str | Path | None = None, html_title: str = "harpy walk replay",
                 viewer: ReplayViewer | None = None) -> Path:
    """Write ``path`` (HTML): the walk of ``trajectory`` (a WalkLog's arrays), with the
    server of ``viewer`` (a fresh one if None; either way, used once)."""
    with contextlib.ExitStack() as stack:
        if viewer is None:
            viewer = stack.enter_context(ReplayViewer())
        return _write_replay(robot, trajectory, Path(path), fps, urdf, html_title,
                             viewer.get())


def _write_replay(robot, trajectory, path: Path, fps: float, urdf, html_title: str,
                  viewer: meshcat.Visualizer) -> Path:
    model = robot.model
    visual = visual_model(robot, urdf)
    visual_data = visual.createData()
    data = model.createData()
    # A side view (the walk is in the x-z plane) that follows the hip.
    viewer["/Grid"].set_property("visible", False)
    viewer["/Axes"].set_property("visible", False)
    viewer["/Cameras/default/rotated/<object>"].set_property(
        "position", list(CAMERA_OFFSET))
    shapes = []
    for index, item in enumerate(visual.geometryObjects):
        shape = item.geometry
        material = geometry.MeshLambertMaterial(color=_colour(item.meshColor))
        if type(shape).__name__ == "Cylinder":
            mesh, extra = geometry.Cylinder(2 * shape.halfLength, shape.radius), _Y_TO_Z
        elif type(shape).__name__ == "Sphere":
            mesh, extra = geometry.Sphere(shape.radius), np.eye(4)
        else:
            raise ModelError(f"replay draws cylinders and spheres; {item.name} is a"
                             f" {type(shape).__name__}")
        viewer["robot"][item.name].set_object(mesh, material)
        shapes.append((index, item.name, extra))
    q = trajectory["q"]
    span = float(q[:, 0].min()) - 0.5, float(q[:, 0].max()) + 0.5
    ground = geometry.Box([span[1] - span[0], 0.4, 0.01])
    viewer["ground"].set_object(ground, geometry.MeshLambertMaterial(color=0x9a9a8a))
    viewer["ground"].set_transform(tf.translation_matrix([sum(span) / 2, 0.0, -0.005]))
    arrows = {"thrust": 0x1f77b4, "left_force": 0x2ca02c, "right_force": 0xd62728}
    for name, colour in arrows.items():
        viewer["arrows"][name].set_object(geometry.Cylinder(1.0, ARROW_RADIUS),
                                          geometry.MeshLambertMaterial(color=colour))

    animation = meshcat.animation.Animation(default_framerate=fps)
    times = trajectory["t"]
    thruster = model.getFrameId("thruster")
    feet = {foot: model.getFrameId(f"{foot}_foot") for foot in robot.feet}
    samples = np.searchsorted(times, np.arange(times[0], times[-1], 1.0 / fps))
    for frame, sample in enumerate(samples):
        configuration = q[sample]
        pin.framesForwardKinematics(model, data, configuration)
        pin.updateGeometryPlacements(model, data, visual, visual_data, configuration)
        with animation.at_frame(viewer, frame) as at:
            at["/Cameras/default"].set_transform(
                tf.translation_matrix([configuration[0], 0.0, CAMERA_HEIGHT]))
            for index, name, extra in shapes:
                at["robot"][name].set_transform(visual_data.oMg[index].homogeneous @ extra)
            placement = data.oMf[thruster]
            thrust = trajectory["thrust"][sample]
            _set_arrow(at["arrows"]["thrust"], placement.translation + ARROW_OFFSET,
                       placement.rotation[:, 2] * thrust * THRUST_SCALE)
            forces = trajectory["forces"][sample]
            for k, (foot, frame_id) in enumerate(feet.items()):
                force = np.array([forces[2 * k], 0.0, forces[2 * k + 1]])
                _set_arrow(at["arrows"][f"{foot}_force"],
                           data.oMf[frame_id].translation + ARROW_OFFSET,
                           force * FORCE_SCALE)
    viewer.set_animation(animation, play=True, repetitions=1000)
    html = viewer.static_html().replace("<title>MeshCat</title>",
                                        f"<title>{html_title}</title>", 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html)
    return path
