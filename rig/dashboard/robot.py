"""The picture of the robot, redrawn at every tick from the newest plant sample shown:

- a side view centred on the axle: the body at its tilt alpha (positive: the centre of mass
  ahead, to the right), the wheel with spokes turned by its angle over the ground (the
  motor's angle relative to the body plus the body's tilt), and ground marks that slide
  by the distance rolled, so that a robot driving off is seen to move;
- a top view: the path over the plots' window (the `plant` source's x, y) and the robot at
  its position, pointing along its heading theta, with its two wheels a track apart.

Sizes are the run's own (`RunSetup`: wheel radius, centre-of-mass height, track). The
sources `robot-side` and `robot-top` also carry the sample's t and angles, so that what is
drawn can be checked against the plant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from bokeh.models import ColumnDataSource, Range1d
from bokeh.plotting import figure

from rig.dashboard.frames import frame, keeps
from rig.dashboard.signals import DEG, RunSetup

BODY, WHEEL, GROUND = "#1f77b4", "#333333", "#8c6d31"
SIDE_FRAME = (380, 300)  # px; the side view's data ranges keep these proportions (equal scales)
SPOKES = 4
ASPECT = SIDE_FRAME[0] / SIDE_FRAME[1]  # the top view's width over its height, in metres as in pixels
Extent = tuple[float, float, float, float]  # x_min, x_max, y_min, y_max [m]


class RobotPicture:
    """The two views and their sources: one row for the side view's wheel, body and label,
    its lines (spokes and ground marks), the top view's shapes (body and wheels); one update
    each per tick."""

    def __init__(self, plant_source: ColumnDataSource) -> None:
        self.side = ColumnDataSource({}, name="robot-side")
        self.side_lines = ColumnDataSource({"xs": [], "ys": []})
        self.top = ColumnDataSource({}, name="robot-top")
        self.side_view = self._side_view()
        self.top_view = self._top_view(plant_source)
        self._setup: RunSetup | None = None
        self.show(None, RunSetup())

    def _side_view(self) -> figure:
        p = figure(
            frame_width=SIDE_FRAME[0],
            frame_height=SIDE_FRAME[1],
            x_range=Range1d(-1, 1),
            y_range=Range1d(0, 1),
            tools="",
            toolbar_location=None,
            title="side view",
            name="robot-side-view",
            x_axis_location=None,  # no axes: each would be measured again at every paint
            y_axis_location=None,
        )
        p.grid.visible = False
        p.segment(x0=-1e3, y0=0, x1=1e3, y1=0, color=GROUND, line_width=2)
        p.circle("axle_x", "axle_y", radius="r", source=self.side, fill_color="#dddddd", line_color=WHEEL, line_width=3)
        p.multi_line("xs", "ys", source=self.side_lines, color=WHEEL, line_width=2)
        p.segment(
            "axle_x",
            "axle_y",
            "top_x",
            "top_y",
            source=self.side,
            color=BODY,
            line_width=16,
            line_cap="round",
            line_alpha=0.85,
        )
        p.scatter("com_x", "com_y", source=self.side, size=14, color="#d62728")
        p.text("label_x", "label_y", text="label", source=self.side, text_font_size="12px", text_baseline="top")
        return p

    def _top_view(self, plant_source: ColumnDataSource) -> figure:
        p = figure(
            frame_width=SIDE_FRAME[0],
            frame_height=SIDE_FRAME[1],
            x_range=Range1d(-1, 1),
            y_range=Range1d(-1, 1),
            tools="",
            toolbar_location=None,
            title="top view: path over the window, heading",
            name="robot-top-view",
        )
        p.xaxis.axis_label, p.yaxis.axis_label = "x (east) [m]", "y (north) [m]"
        p.line("x", "y", source=plant_source, color="#999999", line_width=2)
        p.patches("xs", "ys", source=self.top, fill_color="colour", line_color="colour", fill_alpha=0.85)
        return p

    def show(self, sample: Mapping[str, float] | None, setup: RunSetup, path: Extent | None = None) -> None:
        """Draw the robot as in `sample` (a plant row: t, x, y, theta, alpha, phi_L, phi_R), the
        top view framing `path` (the x, y extent of the path it shows) and the robot."""
        if setup is not self._setup:
            self._setup = setup
            self._fit(setup)
        s = dict.fromkeys(("t", "x", "y", "theta", "alpha", "phi_L", "phi_R"), 0.0) | dict(sample or {})
        self._draw_side(s, setup)
        self._frame_top(path or (s["x"], s["x"], s["y"], s["y"]), setup)
        self._draw_top(s, setup)

    def _frame_top(self, path: Extent, setup: RunSetup) -> None:
        """The top view's ranges: kept while the path is well inside them and fills a good part of
        them, else a new frame around it, its size a round number of metres. Ranges that follow the
        path at every update (auto-ranging) change the axes' tick labels at every update, and the
        browser measures the axes and lays the view out again each time."""
        x0, x1, y0, y1 = path
        pad = setup.track + 2 * setup.r_wheel  # the robot's own size around the path
        x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
        xr, yr = self.top_view.x_range, self.top_view.y_range
        y_as_x = (y1 - y0) * ASPECT  # the path's height in the view's width (equal scales)
        if keeps(x0, x1, xr.start, xr.end, y_as_x) and yr.start <= y0 and y1 <= yr.end:
            return
        start, end = frame(x0, x1, y_as_x, old=(xr.start, xr.end))
        half_height, cy = (end - start) / 2 / ASPECT, (y0 + y1) / 2
        xr.update(start=start, end=end)
        yr.update(start=cy - half_height, end=cy + half_height)

    def _fit(self, setup: RunSetup) -> None:
        """Side view ranges for this robot's size, with equal scales on both axes."""
        height = setup.r_wheel + 1.6 * setup.l_com + 0.3
        half_width = height * SIDE_FRAME[0] / SIDE_FRAME[1] / 2
        self.side_view.x_range.update(start=-half_width, end=half_width)
        self.side_view.y_range.update(start=-0.15, end=height - 0.15)

    def _draw_side(self, s: Mapping[str, float], setup: RunSetup) -> None:
        r, l, alpha = setup.r_wheel, setup.l_com, s["alpha"]
        wheel = (s["phi_L"] + s["phi_R"]) / 2 + alpha  # the wheel's angle over the ground (clockwise)
        up = (math.sin(alpha), math.cos(alpha))
        half_width = self.side_view.x_range.end
        self.side.data = {
            "t": [s["t"]],
            "alpha": [alpha],
            "wheel": [wheel],
            "r": [r],
            "axle_x": [0.0],
            "axle_y": [r],
            "com_x": [l * up[0]],
            "com_y": [r + l * up[1]],
            "top_x": [1.6 * l * up[0]],
            "top_y": [r + 1.6 * l * up[1]],
            "label_x": [-half_width * 0.95],
            "label_y": [self.side_view.y_range.end * 0.97],
            "label": [f"t {s['t']:.2f} s   tilt {alpha * DEG:+.2f}°   wheel {wheel * DEG % 360:.0f}°"],
        }
        angles = -wheel + np.arange(SPOKES) * (2 * math.pi / SPOKES)
        spokes = [([0.0, r * math.cos(a)], [r, r + r * math.sin(a)]) for a in angles]
        spacing = r / 2
        offset = (r * wheel) % spacing  # the ground slides back by the distance rolled
        marks = [
            ([x, x - 0.06], [0.0, -0.08])
            for x in np.arange(-half_width - spacing, half_width + spacing, spacing) - offset
        ]
        self.side_lines.data = {"xs": [xs for xs, _ in spokes + marks], "ys": [ys for _, ys in spokes + marks]}

    def _draw_top(self, s: Mapping[str, float], setup: RunSetup) -> None:
        """The body, a triangle pointing along the heading, and the two wheels, a track apart."""
        x, y, th, r, half = s["x"], s["y"], s["theta"], setup.r_wheel, setup.track / 2
        ahead, left = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
        centre = np.array([x, y])
        nose, back = centre + 0.7 * half * ahead, centre - 0.35 * half * ahead
        shapes = [[nose, back + 0.8 * half * left, back - 0.8 * half * left]]
        for side in (1, -1):
            hub, w = centre + side * half * left, 0.08 * half * left
            shapes.append([hub - r * ahead - w, hub + r * ahead - w, hub + r * ahead + w, hub - r * ahead + w])
        self.top.data = {
            "t": [s["t"]] * 3,
            "theta": [th] * 3,
            "x": [x] * 3,
            "y": [y] * 3,
            "xs": [[p[0] for p in shape] for shape in shapes],
            "ys": [[p[1] for p in shape] for shape in shapes],
            "colour": [BODY, WHEEL, WHEEL],
        }
