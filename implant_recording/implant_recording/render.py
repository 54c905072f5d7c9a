"""``implant-bag render``: a side view of every recorded step, as an MP4 or a GIF.

All three robots are planar (they move in the world's x-z plane), so matplotlib draws them exactly from the
recorded joint states: the model's geoms are posed by forward kinematics (``implant_core.geometry``), capsules drawn
as round-capped strokes of their true width, the camera following the robot. The planner's candidate rollouts
(``planner/candidates``, when recorded) are overlaid, colored by estimated return, the chosen one in blue; the
step, the return so far, the injected noise and the planning time are written on each frame. A damaged
recording (a killed recorder) renders up to the damage.
"""

from __future__ import annotations

import bisect
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from implant_recording.reader import Recording
from implant_ros import topics

VIEW_WIDTH_M = 4.0  # the camera's field, metres along x
FIGURE_INCHES = (6.4, 3.6)
LINE_STRIP = 4  # visualization_msgs/Marker (decoded recordings carry no constants)


class RenderError(ValueError):
    """The recording cannot be rendered (no joint states, an unknown robot, a bad option)."""


@dataclass
class Frame:
    stamp: int
    qpos: np.ndarray
    episode: int = -1
    step: int = -1
    episode_return: float = float("nan")
    noise: float = float("nan")
    planning_ms: float = float("nan")


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def environment_of(recording: Recording):
    """The recorded robot: from the run's metadata, else from the joint names of its states."""
    from implant_core.envs import ENV_NAMES, Environment

    name = recording.run_metadata().get("environment")
    if name in ENV_NAMES:
        return Environment.named(name)
    for _, msg in recording.decoded_relative(topics.JOINT_STATES):
        for candidate in ENV_NAMES:
            env = Environment.named(candidate)
            if sorted(env.joint_names) == sorted(msg.name):
                return env
        break
    raise RenderError(f"{recording.path}: no environment in the run metadata and no joint states of a known robot")


def frames_of(recording: Recording, env, start_s: float = 0.0, end_s: float | None = None,
              every: int = 1, episode: int | None = None) -> list[Frame]:
    """One frame per recorded state in [start_s, end_s] (sim seconds from the first state), every ``every``-th."""
    if every < 1:
        raise RenderError(f"every must be >= 1, got {every}")
    steps = {_stamp(m): m for _, m in recording.decoded_relative(topics.EPISODE_STEP)}
    noise = {_stamp(m): float(np.linalg.norm(m.noise)) for _, m in recording.decoded_relative(
        topics.APPLIED_PERTURBATION) if len(m.noise)}
    planning = {_stamp(m): float(m.planning_time_ms) for _, m in recording.decoded_relative(topics.PLANNER_DIAGNOSTICS)}
    frames: list[Frame] = []
    first = None
    for _, msg in recording.decoded_relative(topics.JOINT_STATES):
        stamp = _stamp(msg)
        first = stamp if first is None else first
        t = (stamp - first) / 1e9
        if t < start_s - 1e-9 or (end_s is not None and t > end_s + 1e-9):  # a stamp on a bound is in
            continue
        index = {name: i for i, name in enumerate(msg.name)}
        try:
            qpos = np.array([msg.position[index[name]] for name in env.joint_names])
        except KeyError:
            continue  # not this robot's state
        step = steps.get(stamp)
        if episode is not None and (step is None or step.episode != episode):
            continue
        frames.append(Frame(stamp, qpos, step.episode if step else -1, step.step if step else -1,
                            float(step.episode_return) if step else float("nan"), noise.get(stamp, float("nan")),
                            planning.get(stamp, float("nan"))))
    return frames[::every]


def holds(recording: Recording, env) -> str:
    """What a recording holds to draw, for an error that says why nothing was: its episodes and sim times."""
    frames = frames_of(recording, env)
    if not frames:
        return "it holds no joint states of the robot"
    spans: dict[int, list[float]] = {}
    first = frames[0].stamp
    for frame in frames:
        spans.setdefault(frame.episode, []).append((frame.stamp - first) / 1e9)
    parts = [f"episode {e} from {min(t):.3f} s to {max(t):.3f} s" if e >= 0 else f"{len(t)} states outside an "
             f"episode" for e, t in sorted(spans.items())]
    return f"it holds {', '.join(parts)} (--start/--end in sim seconds from the first state, --episode)"


def render(recording: Recording, out: str | Path, fps: float | None = None, start_s: float = 0.0,
           end_s: float | None = None, every: int = 1, episode: int | None = None, progress: bool = True,
           dpi: int = 100) -> int:
    """Write the side view of ``recording`` to ``out`` (.mp4 or .gif); returns the number of frames.

    :param fps: frames per second of the video (default: real time, 1 / (dt * every)).
    :param start_s: first sim second to draw, from the first recorded state.
    :param end_s: last sim second to draw (None: to the end).
    :param every: draw every ``every``-th recorded state.
    :param episode: draw only this episode.
    :raises RenderError: no frames in the range, an unknown robot, an unknown format.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
    from tqdm import tqdm

    from implant_core.geometry import GeomPoser, robot_geoms

    out = Path(out)
    if out.suffix not in (".mp4", ".gif"):
        raise RenderError(f"{out}: the video must be .mp4 or .gif")
    env = environment_of(recording)
    frames = frames_of(recording, env, start_s, end_s, every, episode)
    if not frames:
        raise RenderError(f"{recording.path}: no recorded states in the range asked for; {holds(recording, env)}")
    fps = fps or 1.0 / (env.dt * every)
    if out.suffix == ".mp4":
        writer = FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
        _use_ffmpeg(matplotlib)
    else:
        writer = PillowWriter(fps=min(fps, 50.0))  # GIF frame times are whole hundredths of a second

    candidates = sorted((_stamp(m.markers[1]) if len(m.markers) > 1 else 0, m)
                        for _, m in recording.decoded_relative(topics.PLANNER_CANDIDATES))
    candidate_stamps = [s for s, _ in candidates]
    shapes = [s for s in robot_geoms(env) if s.kind != "plane"]
    poser = GeomPoser(env)

    fig, ax = plt.subplots(figsize=FIGURE_INCHES, dpi=dpi)
    fig.subplots_adjust(0, 0, 1, 1)
    height = VIEW_WIDTH_M * FIGURE_INCHES[1] / FIGURE_INCHES[0]
    points_per_m = FIGURE_INCHES[0] * 72 / VIEW_WIDTH_M
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_facecolor("#f4f6f4")
    fig.patch.set_facecolor("#f4f6f4")
    floor = ax.axhspan(-1.0, 0.0, color="#9fb59f")
    ticks = [ax.axvline(0, color="#7f977f", linewidth=0.6, zorder=0) for _ in range(int(VIEW_WIDTH_M) + 2)]
    bodies = [ax.plot([], [], solid_capstyle="round", color=shape.rgba[:3], linewidth=2 * shape.size[0] * points_per_m,
                      zorder=3)[0] for shape in shapes]
    paths = [ax.plot([], [], linewidth=0.8, zorder=2)[0] for _ in range(64)]
    text = ax.text(0.02, 0.96, "", transform=ax.transAxes, va="top", ha="left", family="monospace", fontsize=8)
    del floor

    def draw(i: int):
        frame = frames[i]
        poser.set_state(frame.qpos)
        x0 = float(frame.qpos[0])
        ax.set_xlim(x0 - VIEW_WIDTH_M / 2, x0 + VIEW_WIDTH_M / 2)
        ax.set_ylim(-0.25, height - 0.25)
        for k, tick in enumerate(ticks):
            tick.set_xdata([np.floor(x0 - VIEW_WIDTH_M / 2) + k] * 2)
        for shape, line in zip(shapes, bodies):
            if shape.kind in ("capsule", "cylinder"):
                a, b = poser.capsule_ends(shape)
                line.set_data([a[0], b[0]], [a[2], b[2]])
            else:
                centre = poser.data.geom_xpos[shape.index]
                line.set_data([centre[0]], [centre[2]])
        k = bisect.bisect_right(candidate_stamps, frame.stamp) - 1
        drawn = candidates[k][1].markers if k >= 0 and frame.stamp - candidate_stamps[k] <= 0.25e9 else []
        strips = [m for m in drawn if m.type == LINE_STRIP]
        for line, marker in zip(paths, strips):
            line.set_data([p.x for p in marker.points], [p.z for p in marker.points])
            line.set_color((marker.color.r, marker.color.g, marker.color.b))
            line.set_alpha(marker.color.a)
            line.set_linewidth(2.0 if marker.scale.x > 0.02 else 0.8)
        for line in paths[len(strips):]:
            line.set_data([], [])
        t = (frame.stamp - frames[0].stamp) / 1e9 + start_s
        lines = [f"t {t:6.2f} s   episode {frame.episode}   step {frame.step}",
                 f"return {frame.episode_return:8.1f}" if np.isfinite(frame.episode_return) else "return -"]
        if np.isfinite(frame.noise):
            lines.append(f"noise |n| {frame.noise:.3f}")
        if np.isfinite(frame.planning_ms):
            lines.append(f"planning {frame.planning_ms:.1f} ms")
        text.set_text("\n".join(lines))
        return [*bodies, *paths, text]

    bar = tqdm(total=len(frames), desc="render", unit="frame", disable=not progress, mininterval=1.0)
    animation = FuncAnimation(fig, draw, frames=len(frames), blit=False, cache_frame_data=False)
    try:
        animation.save(str(out), writer=writer, dpi=dpi, progress_callback=lambda i, n: bar.update(1))
    finally:
        bar.close()
        plt.close(fig)
    return len(frames)


def _use_ffmpeg(matplotlib) -> None:
    """matplotlib's ffmpeg: the system's, else the one the imageio-ffmpeg wheel carries."""
    if shutil.which(matplotlib.rcParams["animation.ffmpeg_path"]):
        return
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RenderError("an .mp4 needs ffmpeg (install it, or pip install imageio-ffmpeg); a .gif does not") \
            from None
    matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
