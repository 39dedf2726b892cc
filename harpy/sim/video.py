"""The walk as a GIF for papers and slides: the side view of the planar robot (its visual
shapes projected on the x-z plane), with the replay's arrows, overlay and legend, from the
same ``harpy.sim.scene.Scene`` at ``harpy.sim.scene.VIDEO_RATE``.

Written with matplotlib's movie-writer protocol (``AbstractMovieWriter``), for speed
(the video is drawn while ``harpy walk`` waits): each frame draws only what moves over a
background drawn once (blitting); Pillow writes the overlay's lines, which change every
frame, in under a millisecond where matplotlib took over twenty here; and every frame is
quantised to one palette, where ``PillowWriter`` finds a palette for each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import font_manager
from matplotlib.animation import AbstractMovieWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from PIL import Image, ImageDraw, ImageFont

from harpy.sim.scene import Scene

SIZE = (640, 360)           # pixels
DPI = 100
VIEW_WIDTH = 1.6            # m of the x-z plane across the picture, centred on the hip
GROUND_TILE = 0.1           # m, as in the replay
GROUND_DEPTH = 0.03         # m, the tiled strip under the ground's surface
PALETTE_COLOURS = 96
OVERLAY_AT, OVERLAY_FONT_SIZE = (8, 6), 11   # pixels


class GifWriter(AbstractMovieWriter):
    """A GIF of the frames its caller draws on the figure's canvas (``grab_frame`` reads
    the canvas as it is and writes ``overlay``'s lines at its top left), quantised to one
    palette: the first frame's, with ``colours`` (RGB, 0 to 1) given room in it, so that an
    arrow absent from the first frame keeps its colour."""

    def __init__(self, fps: float, colours=()):
        super().__init__(fps=fps)
        self.colours = [tuple(round(255 * c) for c in colour) for colour in colours]

    def setup(self, fig, outfile, dpi=None):
        super().setup(fig, outfile, dpi)
        self._frames: list[Image.Image] = []
        self._palette: Image.Image | None = None
        self._font = ImageFont.truetype(font_manager.findfont(
            font_manager.FontProperties(family="monospace")), OVERLAY_FONT_SIZE)

    def grab_frame(self, overlay: str = "", **savefig_kwargs):
        canvas = self.fig.canvas
        image = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(),
                                 "raw", "RGBA", 0, 1).convert("RGB")
        if overlay:
            draw = ImageDraw.Draw(image)
            box = draw.multiline_textbbox(OVERLAY_AT, overlay, font=self._font)
            draw.rectangle((box[0] - 4, box[1] - 3, box[2] + 4, box[3] + 3), fill="white")
            draw.multiline_text(OVERLAY_AT, overlay, fill="black", font=self._font)
        if self._palette is None:
            swatches = Image.new("RGB", (image.width, image.height // 4), "white")
            width = image.width // max(len(self.colours), 1)
            for k, colour in enumerate(self.colours):
                swatches.paste(colour, (k * width, 0, (k + 1) * width, swatches.height))
            source = Image.new("RGB", (image.width, image.height + swatches.height))
            source.paste(image)
            source.paste(swatches, (0, image.height))
            self._palette = source.quantize(PALETTE_COLOURS, method=Image.Quantize.MEDIANCUT)
        self._frames.append(image.quantize(palette=self._palette, dither=Image.Dither.NONE))

    def finish(self):
        self._frames[0].save(self.outfile, save_all=True, append_images=self._frames[1:],
                             duration=round(1000 / self.fps), loop=0, optimize=False)


def _points_per_metre() -> float:
    return SIZE[0] / VIEW_WIDTH * 72.0 / DPI


def write_video(scene: Scene, path: str | Path) -> Path:
    """Write ``path`` (GIF) from ``scene`` (built at ``harpy.sim.scene.VIDEO_RATE``)."""
    path = Path(path)
    figure = Figure(figsize=(SIZE[0] / DPI, SIZE[1] / DPI), dpi=DPI)
    canvas = FigureCanvasAgg(figure)  # blitting needs Agg's buffer
    axis = figure.add_axes((0, 0, 1, 1))
    axis.set_axis_off()
    height = VIEW_WIDTH * SIZE[1] / SIZE[0]
    axis.set_xlim(-VIEW_WIDTH / 2, VIEW_WIDTH / 2)
    axis.set_ylim(scene.follow_z - height / 2, scene.follow_z + height / 2)
    axis.axhspan(scene.follow_z - height, 0.0, color="#d4d4cc", zorder=0)
    tiles = LineCollection([], colors="#a8a89e", linewidths=GROUND_DEPTH * _points_per_metre(),
                           animated=True)
    axis.add_collection(tiles)
    # The tiles' x in the world, the view's x from the hip.
    edges = np.arange(np.floor(scene.ground[0] / (2 * GROUND_TILE)) * 2 * GROUND_TILE,
                      scene.ground[1], 2 * GROUND_TILE)

    # The shapes on the x-z plane, every frame at once: a segment per cylinder, a dot per
    # sphere, each kind one artist.
    scale = _points_per_metre()
    kinds = np.array([shape.kind for shape in scene.shapes])
    centres = scene.placements[:, :, [0, 2], 3] - np.stack(
        [scene.follow_x, np.zeros_like(scene.follow_x)], axis=1)[:, None, :]
    half = (0.5 * np.array([shape.length for shape in scene.shapes])[None, :, None]
            * scene.placements[:, :, [0, 2], 2])
    segments = np.stack([centres - half, centres + half], axis=2)[:, kinds == "cylinder"]
    cylinders = [shape for shape in scene.shapes if shape.kind == "cylinder"]
    spheres = [shape for shape in scene.shapes if shape.kind == "sphere"]
    links = LineCollection([], colors=[shape.colour for shape in cylinders],
                           linewidths=[2 * shape.radius * scale for shape in cylinders],
                           capstyle="round", animated=True)
    axis.add_collection(links)
    joints = axis.scatter(np.zeros(len(spheres)), np.zeros(len(spheres)),
                          s=[(2 * shape.radius * scale) ** 2 for shape in spheres],
                          c=[shape.colour for shape in spheres], linewidths=0, animated=True)
    arrows = axis.quiver(np.zeros(len(scene.arrow_styles)), np.zeros(len(scene.arrow_styles)),
                         np.zeros(len(scene.arrow_styles)), np.zeros(len(scene.arrow_styles)),
                         color=[style.colour for style in scene.arrow_styles], angles="xy",
                         scale_units="xy", scale=1.0, width=0.004, minlength=0,
                         animated=True)
    axis.legend(handles=[Line2D([], [], color=style.colour, lw=2.5, label=style.label)
                         for style in scene.arrow_styles], loc="upper right", fontsize=7,
                title=scene.legend, title_fontsize=6.5, framealpha=0.85)
    # The overlay's lines are written by the writer, over each frame (GifWriter).
    canvas.draw()
    background = canvas.copy_from_bbox(figure.bbox)

    names = [style.name for style in scene.arrow_styles]
    writer = GifWriter(scene.playback.fps, [shape.colour for shape in scene.shapes]
                       + [style.colour for style in scene.arrow_styles])
    with writer.saving(figure, str(path), DPI):
        for k in range(len(scene.playback)):
            x0 = scene.follow_x[k]
            canvas.restore_region(background)
            shown = edges[(edges > x0 - VIEW_WIDTH) & (edges < x0 + VIEW_WIDTH)] - x0
            tiles.set_segments([((e, -GROUND_DEPTH / 2), (e + GROUND_TILE, -GROUND_DEPTH / 2))
                                for e in shown])
            links.set_segments(segments[k])
            joints.set_offsets(centres[k, kinds == "sphere"])
            starts = np.array([scene.arrows[name][k, 0, [0, 2]] for name in names])
            vectors = np.array([scene.arrows[name][k, 1, [0, 2]] for name in names])
            arrows.set_offsets(starts - (x0, 0.0))
            arrows.set_UVC(vectors[:, 0], vectors[:, 1])
            for artist in (tiles, links, joints, arrows):
                axis.draw_artist(artist)
            writer.grab_frame(overlay="\n".join(scene.overlay[k]))
    return path
