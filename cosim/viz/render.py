"""Bird's-eye renders of a run in the paper's style: lanes blue, ego yellow, agents grey, with time stamps.

The view either follows the ego (``frame="follow"``: a 120 m square around it) or stays fixed on the square that
holds the ego's whole drive (``frame="fixed"``: every panel and frame shows the same place, so motion reads as
motion). A PNG is a strip of four moments (start, thirds, end); a GIF or MP4 animates every step at ``fps`` frames
per second (10 is real time at 0.1-s steps). Each picture has a legend and a scale bar. The lane map and the
agents' box sizes come from the scenario the run recorded in ``result.json``; where that folder is gone, lanes are
read from the run's own ``network.net.xml`` and boxes get 4.5 x 1.8 m.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cosim.core.history import SimulationHistory
from cosim.errors import CosimError
from cosim.geometry.boxes import box_corners
from cosim.geometry.frames import PACIFICA_LENGTH, PACIFICA_WIDTH
from cosim.viz import pyplot

VIEW_M = 60.0
ANIMATION_DPI = 80
FRAMES = ("follow", "fixed")
LANE_FILL, LANE_LINE, EGO, AGENT, PLAN, PROPOSAL = "#cfe0f5", "#3b6fb6", "#f2c12e", "#8c8c8c", "#d9480f", "#f4a261"
WORLD = "#2b8a3e"  # the world model's predicted agents


def _inputs(run: Path):
    result_path, history_path = run / "result.json", run / "history.npz"
    if not result_path.is_file() or not history_path.is_file():
        raise CosimError("not a run folder of one scenario (needs result.json and history.npz)", run)
    try:
        result = json.loads(result_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CosimError(f"corrupt result file: {err}", result_path) from None
    history = SimulationHistory.load(history_path)
    scenario_path = Path(result.get("files", {}).get("scenario", ""))
    sizes = np.tile([4.5, 1.8], (len(history.agent_ids), 1))
    ego_size = (PACIFICA_LENGTH, PACIFICA_WIDTH)
    if scenario_path.is_dir():
        from cosim.scenario import load

        scenario = load(scenario_path)
        lanes = [(lane.centerline, lane.width) for lane in scenario.lane_graph.lanes]
        rows = scenario.agents.index
        for k, agent_id in enumerate(history.agent_ids):
            if agent_id in rows:
                sizes[k] = scenario.agents.length[rows[agent_id]], scenario.agents.width[rows[agent_id]]
        ego_size = (float(scenario.ego.length[0]), float(scenario.ego.width[0]))
    elif (run / "network.net.xml").is_file():
        from cosim.sumo.network import lane_graph_from_net

        lanes = [(lane.centerline, lane.width) for lane in lane_graph_from_net(run / "network.net.xml").lanes]
    else:
        raise CosimError("neither the run's scenario nor its network.net.xml is there to draw lanes from", run)
    return result, history, lanes, sizes, ego_size


def _draw_map(ax, lanes) -> None:
    from matplotlib.collections import LineCollection, PolyCollection

    polys = []
    for centerline, width in lanes:
        d = np.gradient(centerline, axis=0)
        n = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        polys.append(np.vstack([centerline + n * width / 2, (centerline - n * width / 2)[::-1]]))
    ax.add_collection(PolyCollection(polys, facecolors=LANE_FILL, edgecolors="none", zorder=0))
    ax.add_collection(LineCollection([c for c, _ in lanes], colors=LANE_LINE, linewidths=0.6, zorder=1))


def _fixed_view(history: SimulationHistory) -> tuple[float, float, float]:
    """Centre and half-size of the square holding the ego's whole drive with VIEW_M / 2 around it."""
    lo, hi = history.ego[:, :2].min(axis=0), history.ego[:, :2].max(axis=0)
    centre = (lo + hi) / 2
    return float(centre[0]), float(centre[1]), float(max(hi - lo) / 2 + VIEW_M / 2)


def _decorate(ax, half_m: float, plans: bool, legend: bool = True, opaque: bool = False) -> None:
    """The legend (what each colour is; ``opaque`` for animations, see :func:`_freeze_legend`) and a scale bar of a
    round length near a fifth of the view."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    handles = [Patch(fc=EGO, ec="#7a5c00", label="ego"), Patch(fc=AGENT, ec="#444444", label="agents"),
               Patch(fc=LANE_FILL, ec=LANE_LINE, label="lanes")]
    if plans:
        handles += [Line2D([], [], color=PLAN, lw=1.2, label="plan"),
                    Line2D([], [], color=PROPOSAL, lw=0.6, label="proposals"),
                    Line2D([], [], color=WORLD, lw=0.8, ls=":", label="world model (boxes at +4 s)")]
    if legend:
        ax.legend(handles=handles, loc="lower left", fontsize=6, framealpha=1.0 if opaque else 0.85,
                  handlelength=1.2)
    bar = next(length for length in (5, 10, 20, 50, 100, 200, 500, 1000, 1e9) if length >= 2 * half_m / 6)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar, f"{bar:g} m", "lower right", pad=0.4, frameon=True,
                                  size_vertical=half_m / 120, fontproperties={"size": 6}))


def _gif_writer_class():
    """matplotlib's Pillow GIF writer with each frame's palette chosen by Pillow's fast octree method (its default,
    median cut, took most of the writing time; the frames are flat colours and their antialiased blends)."""
    from matplotlib import animation
    from PIL import Image

    class GifWriter(animation.PillowWriter):
        def finish(self) -> None:
            frames = [f.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE) for f in self._frames]
            frames[0].save(self.outfile, save_all=True, append_images=frames[1:], duration=int(1000 / self.fps),
                           loop=0)

    return GifWriter


def _freeze_legend(fig, ax) -> None:
    """Replace the (opaque) legend by a picture of itself: it is the same in every frame of an animation, and
    drawing its text anew took half of each frame's time."""
    legend = ax.get_legend()
    fig.canvas.draw()
    x0, y0, x1, y1 = (round(v) for v in legend.get_window_extent().padded(1).extents)  # with its frame's stroke
    height = fig.canvas.get_width_height()[1]
    pixels = np.asarray(fig.canvas.buffer_rgba())[height - y1:height - y0, x0:x1].copy()
    legend.remove()
    fig.figimage(pixels, xo=x0, yo=y0, origin="upper", zorder=10)


def _frame(ax, history: SimulationHistory, sizes, ego_size, step: int, plans: bool, artists: list,
           view: tuple[float, float, float] | None) -> None:
    """Draw one step's vehicles (and plans) as a few collections, replacing the previous step's ``artists``."""
    from matplotlib.collections import LineCollection, PolyCollection

    for artist in artists:
        artist.remove()
    artists.clear()
    present = history.agent_present[:, step]
    boxes = [box_corners(x, y, yaw, length, width)
             for (x, y, yaw, _), (length, width) in zip(history.agent_states[present, step], sizes[present],
                                                         strict=True)]
    artists.append(ax.add_collection(PolyCollection(boxes, facecolors=AGENT, edgecolors="#444444", linewidths=0.5,
                                                    zorder=3), autolim=False))
    ex, ey, eyaw, espeed = history.ego[step]
    artists.append(ax.add_collection(PolyCollection([box_corners(ex, ey, eyaw, *ego_size)], facecolors=EGO,
                                                    edgecolors="#7a5c00", linewidths=0.8, zorder=4), autolim=False))
    if plans and 0 < step <= len(history.plans):
        if history.proposals is not None:
            candidates = [c[np.isfinite(c[:, 0]), :2] for c in history.proposals[step - 1]]
            artists.append(ax.add_collection(LineCollection([c for c in candidates if len(c)], colors=PROPOSAL,
                                                            linewidths=0.5, zorder=5), autolim=False))
        plan = history.plans[step - 1]
        plan = plan[np.isfinite(plan[:, 0])]
        artists += ax.plot(plan[:, 0], plan[:, 1], color=PLAN, lw=1.2, zorder=6, scalex=False, scaley=False)
        if history.world is not None:  # the world model's prediction for the chosen proposal: paths, boxes at the end
            rows = np.flatnonzero(np.isfinite(history.world[step - 1, :, 0, 0]))
            tracks = history.world[step - 1, rows]
            artists.append(ax.add_collection(LineCollection(list(tracks[:, :, :2]), colors=WORLD, linewidths=0.8,
                                                            linestyles=":", zorder=5), autolim=False))
            ends = [box_corners(*track[-1], *sizes[row]) for row, track in zip(rows, tracks, strict=True)]
            artists.append(ax.add_collection(PolyCollection(ends, facecolors="none", edgecolors=WORLD,
                                                            linewidths=0.6, linestyles="--", zorder=5),
                                             autolim=False))
    cx, cy, half = view if view is not None else (ex, ey, VIEW_M)
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    label = f"t = {step * history.dt:5.1f} s   ego {espeed:4.1f} m/s"
    artists.append(ax.text(0.02, 0.97, label, transform=ax.transAxes, va="top", fontsize=8, family="monospace",
                           bbox={"fc": "white", "ec": "none", "alpha": 0.8}))


def render_run(run: str | Path, out: str | Path, plans: bool = False, fps: int = 10, frame: str = "follow",
               stride: int = 1) -> Path:
    """Write ``out`` (.png, .gif or .mp4) for one scenario folder of a run; an animation draws every ``stride``-th
    step (at ``fps / stride`` frames per second, so it still plays in real time at fps 10)."""
    import matplotlib
    from matplotlib import animation

    plt = pyplot()

    run, out = Path(run), Path(out)
    kind = out.suffix.lower()
    if kind not in (".png", ".gif", ".mp4"):
        raise CosimError(f"unknown output type {kind!r} (expected .png, .gif or .mp4)", out)
    if fps < 1:
        raise CosimError(f"--fps must be at least 1, got {fps}")
    if frame not in FRAMES:
        raise CosimError(f"unknown frame {frame!r} (expected one of {', '.join(FRAMES)})")
    if stride < 1:
        raise CosimError(f"the frame stride must be at least 1, got {stride}")
    writer = None
    if kind == ".mp4":
        try:
            import imageio_ffmpeg
        except ImportError:
            raise CosimError("MP4 needs an ffmpeg binary: pip install 'cosim[video]' (or write a .gif)", out) from None
        matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
        writer = animation.FFMpegWriter(fps=fps)
    result, history, lanes, sizes, ego_size = _inputs(run)
    steps = history.ego.shape[0]
    view = _fixed_view(history) if frame == "fixed" else None
    half = view[2] if view is not None else VIEW_M
    out.parent.mkdir(parents=True, exist_ok=True)
    title = f"{result['scenario_id']}  {result['config']['planner']} / {result['config']['agents']}"
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    if kind == ".png":
        picks = sorted({0, steps // 3, 2 * steps // 3, steps - 1})
        fig, axes = plt.subplots(1, len(picks), figsize=(3.6 * len(picks), 3.8))
        for i, (ax, step) in enumerate(zip(np.atleast_1d(axes), picks, strict=True)):
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            _draw_map(ax, lanes)
            _frame(ax, history, sizes, ego_size, step, plans, [], view)
            _decorate(ax, half, plans, legend=i == 0)
        fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(tmp, dpi=110)
    else:
        fig, ax = plt.subplots(figsize=(5, 5), dpi=ANIMATION_DPI)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(title, fontsize=8)
        _draw_map(ax, lanes)
        _decorate(ax, half, plans, opaque=True)
        artists: list = []
        _frame(ax, history, sizes, ego_size, 0, plans, artists, view)
        _freeze_legend(fig, ax)
        writer = writer or _gif_writer_class()(fps=max(1, round(fps / stride)))
        with writer.saving(fig, tmp, dpi=ANIMATION_DPI):  # one draw per frame (FuncAnimation draws each twice)
            for k in range(0, steps, stride):
                _frame(ax, history, sizes, ego_size, k, plans, artists, view)
                writer.grab_frame()
    plt.close(fig)
    tmp.replace(out)
    return out
