"""Frames of a pitch-tracking episode: the renderer behind ``render_mode`` and replay videos.

A frame has three panels:

* a side view of the aircraft, its nose raised by the pitch deviation from trim and its
  elevator deflected by the executed command, a positive command trailing edge down (both
  drawn exaggerated, since the task's deviations are a few degrees: the factors are written
  in the panel);
* the altitude error over the last ``history_s`` seconds against the safe band (shaded), the
  band edge in red;
* the pitch rate ``q`` against its reference ``q_ref`` over the same window.

The renderer only sees :class:`FlightSample` values, which :func:`sample_from_info` makes
from what :class:`envs.f16.F16PitchTrackEnv` publishes (``info["state"]`` and the tracking
keys of ``info``) and :mod:`scenarios.report.replay` makes from a telemetry file: the env
and a replayed episode draw the same frames. Drawing is matplotlib's Agg canvas, a
:class:`~matplotlib.figure.Figure` of its own (never pyplot's global state), so rendering
works without a display; only ``"human"`` mode opens a window, through pyplot.

This module is imported by the env only when a render mode is asked for, so the physics and
the task formulas never load matplotlib.

>>> renderer = PitchTrackRenderer(safe_band_ft=500.0, max_elevator_deg=0.75)
>>> renderer.push(FlightSample(0.0, 1.0, 0.5, 0.0, 20.0, 0.1))
>>> frame = renderer.frame()
>>> frame.shape, frame.dtype
((480, 640, 3), dtype('uint8'))
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon
from matplotlib.transforms import Affine2D

from aircraft.state import StateIndex

__all__ = ["FlightSample", "PitchTrackRenderer", "sample_from_info"]

#: Frame size in pixels (width, height) at :data:`_DPI`.
FRAME_SIZE_PX = (640, 480)
_DPI = 100
#: How much the side view exaggerates the pitch deviation.
PITCH_GAIN = 5.0
#: The drawn deflection of a full elevator command (``max_elevator_deg``), deg.
ELEVATOR_FULL_DRAWN_DEG = 15.0

# A side view of a fighter-like fuselage, nose to the right, in units of its length.
_FUSELAGE = np.array([
    (0.50, 0.00), (0.38, 0.035), (0.18, 0.05), (0.10, 0.09), (0.02, 0.09), (-0.05, 0.05),
    (-0.30, 0.05), (-0.42, 0.22), (-0.50, 0.22), (-0.48, 0.04), (-0.50, -0.03),
    (-0.30, -0.05), (0.30, -0.04),
])
# The horizontal tail's moving surface, hinged at the origin of its own frame.
_ELEVATOR = np.array([(0.0, 0.012), (-0.14, 0.004), (-0.14, -0.004), (0.0, -0.012)])
_ELEVATOR_HINGE = (-0.36, -0.01)


@dataclass(frozen=True)
class FlightSample:
    """What one frame shows of one instant of an episode.

    Attributes:
        t_s: sim time within the episode, s.
        theta_deg: pitch angle deviation from trim, deg.
        q_deg_s: pitch rate (deviation from trim, which is level flight), deg/s.
        q_ref_deg_s: pitch-rate reference, deg/s.
        h_err_ft: altitude error against the reference altitude, ft.
        elevator_deg: executed elevator command about trim, deg.
    """

    t_s: float
    theta_deg: float
    q_deg_s: float
    q_ref_deg_s: float
    h_err_ft: float
    elevator_deg: float


def _get(info: Mapping[str, Any], key: str) -> float:
    value = info.get(key)
    return math.nan if value is None else float(value)


def sample_from_info(info: Mapping[str, Any]) -> FlightSample:
    """The frame sample of an F-16 env's ``info`` (``state`` in radians, the rest as named)."""
    state = np.asarray(info["state"], dtype=float)
    return FlightSample(
        t_s=_get(info, "time_s"),
        theta_deg=math.degrees(state[StateIndex.THETA]),
        q_deg_s=math.degrees(state[StateIndex.Q]),
        q_ref_deg_s=_get(info, "q_ref_deg_s"),
        h_err_ft=_get(info, "h_err_ft"),
        elevator_deg=_get(info, "elevator_deg"),
    )


def _finite_or(value: float, default: float) -> float:
    return value if math.isfinite(value) else default


class PitchTrackRenderer:
    """Keeps the last ``history_s`` seconds of samples and draws them as an RGB frame.

    Args:
        safe_band_ft: half-width of the safe altitude band (``TaskConfig.safe_band_ft``).
        max_elevator_deg: largest elevator command about trim, for the deflection's scale.
        history_s: seconds of the time-series panels.
    """

    def __init__(self, safe_band_ft: float, max_elevator_deg: float,
                 history_s: float = 10.0) -> None:
        self.safe_band_ft = float(safe_band_ft)
        self.max_elevator_deg = float(max_elevator_deg)
        self._elevator_gain = (ELEVATOR_FULL_DRAWN_DEG / self.max_elevator_deg
                               if self.max_elevator_deg > 0 else 1.0)
        self.history_s = float(history_s)
        self._samples: deque[FlightSample] = deque()
        self._figure = Figure(figsize=(FRAME_SIZE_PX[0] / _DPI, FRAME_SIZE_PX[1] / _DPI),
                              dpi=_DPI)
        self._canvas = FigureCanvasAgg(self._figure)
        grid = self._figure.add_gridspec(2, 2, height_ratios=(1.1, 1.0), hspace=0.45,
                                         wspace=0.3, left=0.1, right=0.97, top=0.93,
                                         bottom=0.1)
        self._side = self._figure.add_subplot(grid[0, 0])
        self._altitude = self._figure.add_subplot(grid[0, 1])
        self._rate = self._figure.add_subplot(grid[1, :])
        self._build_side_view(self._side)
        self._build_altitude(self._altitude)
        self._build_rate(self._rate)
        self._animated = (self._body, self._elevator, self._side_text, self._h_line,
                          self._h_text, self._q_ref_line, self._q_line)
        for artist in self._animated:
            artist.set_animated(True)
        #: The altitude panel shows the band with a margin at least.
        self._base_h_top = 1.25 * self.safe_band_ft
        self._h_top = 0.0
        self._q_top = 0.0
        self._background: Any = None
        self._window: Any = None

    # ------------------------------------------------------------------ data
    def reset(self) -> None:
        """Forget the samples and the y limits they set (a new episode)."""
        self._samples.clear()
        self._h_top = self._q_top = 0.0

    def push(self, sample: FlightSample) -> None:
        """Add the newest sample; samples older than ``history_s`` before it are dropped."""
        if self._samples and sample.t_s < self._samples[-1].t_s:
            self.reset()  # time went back: a new episode without reset()
        self._samples.append(sample)
        while self._samples and self._samples[0].t_s < sample.t_s - self.history_s:
            self._samples.popleft()

    # --------------------------------------------------------------- drawing
    def frame(self) -> np.ndarray:
        """The current frame, ``(height, width, 3)`` ``uint8`` RGB.

        The axes, ticks and band are drawn once and kept as a background; a frame redraws
        only the moving artists over it (blitting), unless the data outgrew the y limits,
        which then widen and the background is drawn again.
        """
        if self._update_limits() or self._background is None:
            self._canvas.draw()  # everything but the animated artists
            self._background = self._canvas.copy_from_bbox(self._figure.bbox)
        self._canvas.restore_region(self._background)
        self._update_artists()
        for artist in self._animated:
            self._figure.draw_artist(artist)
        rgba = np.asarray(self._canvas.buffer_rgba())
        return np.array(rgba[..., :3])

    def show(self) -> None:
        """Draw the current frame in a matplotlib window (``render_mode="human"``)."""
        import matplotlib.pyplot as plt  # only here: pyplot picks an interactive backend

        image = self.frame()
        if self._window is None:
            figure = plt.figure("flightbench", figsize=self._figure.get_size_inches())
            axes = figure.add_axes((0.0, 0.0, 1.0, 1.0))
            axes.set_axis_off()
            self._window = axes.imshow(image)
        else:
            self._window.set_data(image)
        plt.pause(1e-3)

    def close(self) -> None:
        """Close the window of ``"human"`` mode, if one was opened."""
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window.figure)
            self._window = None

    def _build_side_view(self, axes: Axes) -> None:
        axes.set_title("side view", fontsize=9)
        axes.set_xlim(-0.65, 0.65)
        axes.set_ylim(-0.4, 0.4)
        axes.set_aspect("equal")
        axes.set_xticks([])
        axes.set_yticks([])
        axes.axhline(0.0, color="0.7", lw=0.8, ls="--")  # the trim attitude
        self._body = Polygon(_FUSELAGE, closed=True, fc="0.35", ec="0.1")
        self._elevator = Polygon(_ELEVATOR, closed=True, fc="tab:orange", ec="0.1")
        axes.add_patch(self._body)
        axes.add_patch(self._elevator)
        self._side_text = axes.text(
            0.02, 0.03, "", transform=axes.transAxes, fontsize=8, family="monospace")
        axes.text(0.98, 0.97, f"pitch x{PITCH_GAIN:g}, elevator x{self._elevator_gain:.3g}",
                  transform=axes.transAxes, fontsize=7, ha="right", va="top", color="0.4")

    def _build_altitude(self, axes: Axes) -> None:
        band = self.safe_band_ft
        axes.set_title("altitude error (ft)", fontsize=9)
        axes.axhspan(-band, band, color="tab:green", alpha=0.12, lw=0)
        for edge in (-band, band):
            axes.axhline(edge, color="tab:red", lw=1.0)
        (self._h_line,) = axes.plot([], [], color="tab:blue", lw=1.5)
        self._h_text = axes.text(0.03, 0.05, "", transform=axes.transAxes, fontsize=8,
                                 family="monospace")
        self._time_axis(axes)

    def _build_rate(self, axes: Axes) -> None:
        axes.set_title("pitch rate (deg/s)", fontsize=9)
        (self._q_ref_line,) = axes.plot([], [], color="0.3", lw=1.2, ls="--", label="q_ref")
        (self._q_line,) = axes.plot([], [], color="tab:blue", lw=1.5, label="q")
        axes.legend(loc="upper left", fontsize=7)
        self._time_axis(axes)

    def _time_axis(self, axes: Axes) -> None:
        axes.set_xlim(-self.history_s, 0.0)
        axes.tick_params(labelsize=7)
        axes.set_xlabel("seconds before now", fontsize=8)

    def _update_limits(self) -> bool:
        """Widen the y limits to hold the data in the window; whether they changed.

        Limits only grow within an episode (:meth:`reset` shrinks them back), so the
        background is redrawn a few times per episode at most.
        """
        h = np.abs([s.h_err_ft for s in self._samples])
        q = np.abs([v for s in self._samples for v in (s.q_deg_s, s.q_ref_deg_s)])
        h_top = max(self._base_h_top, 1.25 * _finite_max(h))
        q_top = 1.25 * max(1.0, _finite_max(q))
        if h_top <= self._h_top and q_top <= self._q_top:
            return False
        # grown with headroom, so that a drift redraws the background now and then only
        self._h_top = max(self._h_top, h_top if h_top == self._base_h_top else 1.5 * h_top)
        self._q_top = max(self._q_top, 1.5 * q_top)
        self._altitude.set_ylim(-self._h_top, self._h_top)
        self._rate.set_ylim(-self._q_top, self._q_top)
        return True

    def _update_artists(self) -> None:
        samples = list(self._samples) or [FlightSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
        now = samples[-1]
        ago = np.array([s.t_s for s in samples]) - now.t_s

        pitch = PITCH_GAIN * _finite_or(now.theta_deg, 0.0)
        body = Affine2D().rotate_deg(pitch)
        elevator = (Affine2D().rotate_deg(self._elevator_gain
                                          * _finite_or(now.elevator_deg, 0.0))
                    .translate(*_ELEVATOR_HINGE).rotate_deg(pitch))
        self._body.set_xy(body.transform(_FUSELAGE))
        self._elevator.set_xy(elevator.transform(_ELEVATOR))
        self._side_text.set_text(f"t {now.t_s:6.1f} s  theta {now.theta_deg:+6.2f} deg\n"
                                 f"elevator {now.elevator_deg:+6.3f} deg")
        self._h_line.set_data(ago, [s.h_err_ft for s in samples])
        self._h_text.set_text(f"h_err {now.h_err_ft:+7.1f} ft")
        self._q_line.set_data(ago, [s.q_deg_s for s in samples])
        self._q_ref_line.set_data(ago, [s.q_ref_deg_s for s in samples])


def _finite_max(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else 0.0
