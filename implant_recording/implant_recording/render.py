"""``implant-bag render``: every recorded step as an MP4 or a GIF: a side view of a planar robot, a 3D view of any.

The robot is posed from the recorded states (``joint_states``, with ``sim/state_complement`` or ``sim/odometry``
for a floating base) by forward kinematics (``implant_core.geometry``). Three views:

- ``side``: matplotlib's side view, exact for a planar robot (Hopper, HalfCheetah, Walker2d: they move in the
  world's x-z plane): capsules as round-capped strokes of their true width, the camera following the robot.
- ``mujoco``: MuJoCo's own renderer, in 3D, a camera tracking the root. It needs an OpenGL backend without a
  display, EGL or OSMesa (the distribution's libegl1 / libosmesa6; the container images have them); MuJoCo picks
  its backend when it is imported (``MUJOCO_GL``), so the view is drawn in a child process with each backend in
  turn.
- ``projection``: a matplotlib 3D projection of the same geoms (capsules as strokes, the rest as points), for a 3D
  robot where no OpenGL backend is present.

``auto`` (the default) draws a planar robot from the side and a 3D one with MuJoCo's renderer, else the
projection, and says which. The planner's candidate rollouts (``planner/candidates``, when recorded) are overlaid,
colored by estimated return, the chosen one in blue; the step, the return so far, the injected noise and the
planning time are written on each frame. A damaged recording (a killed recorder) renders up to the damage.
"""

from __future__ import annotations

import bisect
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from implant_recording.reader import Recording, read_recording
from implant_ros import topics

VIEW_WIDTH_M = 4.0  # the camera's field, metres along x
FIGURE_INCHES = (6.4, 3.6)
LINE_STRIP = 4  # visualization_msgs/Marker (decoded recordings carry no constants)
VIEWS = ("auto", "side", "mujoco", "projection")
GL_BACKENDS = ("egl", "osmesa")
_CHILD = "IMPLANT_RENDER_CHILD"  # set in the child process that draws with MuJoCo's renderer
_NO_GL = 3  # the child's exit status when its backend cannot make an OpenGL context


class RenderError(ValueError):
    """The recording cannot be rendered (no joint states, an unknown robot, a bad option)."""


class Rendered(int):
    """The number of frames written (an int), with the view that drew them (``side``, ``mujoco (egl)``,
    ``projection``...) and, when ``auto`` fell back, why."""

    view: str
    note: str

    def __new__(cls, frames: int, view: str, note: str = "") -> Rendered:
        rendered = super().__new__(cls, frames)
        rendered.view, rendered.note = view, note
        return rendered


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
    """The recorded robot: from the run's metadata (a shipped name or a task file's path), else from the joint
    names of its states."""
    from implant_core.envs import ENV_NAMES, Environment, canonical_env_name

    name = recording.run_metadata().get("environment")
    if name:
        try:
            return Environment.named(canonical_env_name(name))
        except ValueError:
            pass
    for _, msg in recording.decoded_relative(topics.JOINT_STATES):
        for candidate in ENV_NAMES:
            env = Environment.named(candidate)
            if sorted(env.scalar_joints) == sorted(msg.name):
                return env
        break
    raise RenderError(f"{recording.path}: no environment in the run metadata and no joint states of a known robot")


def frames_of(recording: Recording, env, start_s: float = 0.0, end_s: float | None = None,
              every: int = 1, episode: int | None = None) -> list[Frame]:
    """One frame per recorded state in [start_s, end_s] (sim seconds from the first state), every ``every``-th."""
    from implant_ros.conversions import state_from_messages

    if every < 1:
        raise RenderError(f"every must be >= 1, got {every}")
    steps = {_stamp(m): m for _, m in recording.decoded_relative(topics.EPISODE_STEP)}
    noise = {_stamp(m): float(np.linalg.norm(m.noise)) for _, m in recording.decoded_relative(
        topics.APPLIED_PERTURBATION) if len(m.noise)}
    planning = {_stamp(m): float(m.planning_time_ms) for _, m in recording.decoded_relative(topics.PLANNER_DIAGNOSTICS)}
    complements = {_stamp(m): m for _, m in recording.decoded_relative(topics.STATE_COMPLEMENT)} \
        if env.free_joints else {}
    odometry = {_stamp(m): m for _, m in recording.decoded_relative(topics.ODOMETRY)} if env.free_joints else {}
    frames: list[Frame] = []
    first = None
    for _, msg in recording.decoded_relative(topics.JOINT_STATES):
        stamp = _stamp(msg)
        first = stamp if first is None else first
        t = (stamp - first) / 1e9
        if t < start_s - 1e-9 or (end_s is not None and t > end_s + 1e-9):  # a stamp on a bound is in
            continue
        try:
            qpos, _ = state_from_messages(env, msg, odometry.get(stamp), complements.get(stamp))
        except ValueError:
            continue  # not this robot's state, or its floating base is missing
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
           dpi: int = 100, view: str = "auto") -> Rendered:
    """Write a view of ``recording`` to ``out`` (.mp4 or .gif); returns the number of frames and the view.

    :param fps: frames per second of the video (default: real time, 1 / (dt * every)).
    :param start_s: first sim second to draw, from the first recorded state.
    :param end_s: last sim second to draw (None: to the end).
    :param every: draw every ``every``-th recorded state.
    :param episode: draw only this episode.
    :param view: ``auto``, ``side``, ``mujoco`` or ``projection`` (the module's docstring).
    :raises RenderError: no frames in the range, an unknown robot, an unknown format or view, a side view of a 3D
        robot, or ``mujoco`` asked for where no OpenGL backend works.
    """
    out = Path(out)
    if out.suffix not in (".mp4", ".gif"):
        raise RenderError(f"{out}: the video must be .mp4 or .gif")
    if view not in VIEWS:
        raise RenderError(f"view {view!r}: choose from {', '.join(VIEWS)}")
    env = environment_of(recording)
    frames = frames_of(recording, env, start_s, end_s, every, episode)
    if not frames:
        raise RenderError(f"{recording.path}: no recorded states in the range asked for; {holds(recording, env)}")
    planar = not env.free_joints
    chosen = ("side" if planar else "mujoco") if view == "auto" else view
    if chosen == "side" and not planar:
        raise RenderError(f"{env.name} moves in 3D: the side view draws planar robots (--view mujoco or projection)")
    note = ""
    if chosen == "mujoco":
        backend = os.environ.get("MUJOCO_GL", "") if os.environ.get(_CHILD) else ""
        if backend:  # the child process: MuJoCo was imported with this backend
            return Rendered(_animate(env, frames, out, fps, every, start_s, progress, dpi, recording, "mujoco"),
                            f"mujoco ({backend})")
        failures = []
        for backend in GL_BACKENDS:
            reason = _render_in_child(recording.path, out, fps, start_s, end_s, every, episode, progress, dpi,
                                      backend)
            if reason is None:
                return Rendered(len(frames), f"mujoco ({backend})")
            failures.append(f"{backend}: {reason}")
        why = "no OpenGL backend for MuJoCo's renderer (" + "; ".join(failures) + ")"
        if view == "mujoco":
            raise RenderError(f"{why}: install EGL or OSMesa (Debian: libegl1 libegl-mesa0, or libosmesa6), or "
                              "--view projection")
        chosen, note = "projection", f"{why}: a matplotlib projection instead"
    return Rendered(_animate(env, frames, out, fps, every, start_s, progress, dpi, recording, chosen), chosen, note)


def _render_in_child(bag: Path, out: Path, fps, start_s, end_s, every, episode, progress, dpi,
                     backend: str) -> str | None:
    """Draw the ``mujoco`` view in a child process whose MuJoCo uses ``backend``; None when it did, else why not."""
    with tempfile.NamedTemporaryFile("r", suffix=".txt") as failure:
        command = [sys.executable, "-m", "implant_recording.render", str(bag), str(out), "--every", str(every),
                   "--start", repr(start_s), "--dpi", str(dpi), "--failure", failure.name]
        command += ["--fps", repr(fps)] if fps else []
        command += ["--end", repr(end_s)] if end_s is not None else []
        command += ["--episode", str(episode)] if episode is not None else []
        command += [] if progress else ["--no-progress"]
        env = {**os.environ, _CHILD: "1", "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
        done = subprocess.run(command, env=env, stdout=subprocess.DEVNULL)
        reason = Path(failure.name).read_text().strip()
    if done.returncode == 0:
        return None
    if done.returncode == _NO_GL:
        return reason or "no OpenGL context"
    raise RenderError(f"the {backend} renderer failed: {reason or f'exit status {done.returncode}'}")


def _animate(env, frames: list[Frame], out: Path, fps: float | None, every: int, start_s: float, progress: bool,
             dpi: int, recording: Recording, view: str) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
    from tqdm import tqdm

    fps = fps or 1.0 / (env.dt * every)
    if out.suffix == ".mp4":
        writer = FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
        _use_ffmpeg(matplotlib)
    else:
        writer = PillowWriter(fps=min(fps, 50.0))  # GIF frame times are whole hundredths of a second
    candidates = sorted((_stamp(m.markers[1]) if len(m.markers) > 1 else 0, m)
                        for _, m in recording.decoded_relative(topics.PLANNER_CANDIDATES))
    candidate_stamps = [s for s, _ in candidates]

    def candidate_strips(frame: Frame) -> list:
        k = bisect.bisect_right(candidate_stamps, frame.stamp) - 1
        drawn = candidates[k][1].markers if k >= 0 and frame.stamp - candidate_stamps[k] <= 0.25e9 else []
        return [m for m in drawn if m.type == LINE_STRIP]

    fig = plt.figure(figsize=FIGURE_INCHES, dpi=dpi)
    fig.subplots_adjust(0, 0, 1, 1)
    fig.patch.set_facecolor("#f4f6f4")
    draw_robot = {"side": _side_view, "projection": _projection_view, "mujoco": _mujoco_view}[view](
        fig, env, candidate_strips, dpi)
    text = fig.text(0.02, 0.96, "", va="top", ha="left", family="monospace", fontsize=8, zorder=10,
                    bbox={"facecolor": "white", "alpha": 0.6, "edgecolor": "none", "pad": 2})

    def draw(i: int):
        frame = frames[i]
        artists = draw_robot(frame)
        t = (frame.stamp - frames[0].stamp) / 1e9 + start_s
        lines = [f"t {t:6.2f} s   episode {frame.episode}   step {frame.step}",
                 f"return {frame.episode_return:8.1f}" if np.isfinite(frame.episode_return) else "return -"]
        if np.isfinite(frame.noise):
            lines.append(f"noise |n| {frame.noise:.3f}")
        if np.isfinite(frame.planning_ms):
            lines.append(f"planning {frame.planning_ms:.1f} ms")
        text.set_text("\n".join(lines))
        return [*artists, text]

    bar = tqdm(total=len(frames), desc="render", unit="frame", disable=not progress, mininterval=1.0)
    animation = FuncAnimation(fig, draw, frames=len(frames), blit=False, cache_frame_data=False)
    try:
        animation.save(str(out), writer=writer, dpi=dpi, progress_callback=lambda i, n: bar.update(1))
    finally:
        bar.close()
        plt.close(fig)
    return len(frames)


def _side_view(fig, env, candidate_strips, dpi: int):
    """The x-z plane, the camera following the root along x (a planar robot: exact)."""
    from implant_core.geometry import GeomPoser, robot_geoms

    ax = fig.add_axes((0, 0, 1, 1))
    shapes = [s for s in robot_geoms(env) if s.kind != "plane"]
    poser = GeomPoser(env)
    height = VIEW_WIDTH_M * FIGURE_INCHES[1] / FIGURE_INCHES[0]
    points_per_m = FIGURE_INCHES[0] * 72 / VIEW_WIDTH_M
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_facecolor("#f4f6f4")
    ax.axhspan(-1.0, 0.0, color="#9fb59f")
    ticks = [ax.axvline(0, color="#7f977f", linewidth=0.6, zorder=0) for _ in range(int(VIEW_WIDTH_M) + 2)]
    bodies = [ax.plot([], [], solid_capstyle="round", color=shape.rgba[:3], linewidth=2 * shape.size[0] * points_per_m,
                      zorder=3)[0] for shape in shapes]
    paths = [ax.plot([], [], linewidth=0.8, zorder=2)[0] for _ in range(64)]

    def draw(frame: Frame) -> list:
        poser.set_state(frame.qpos)
        x0 = float(frame.qpos[env.root_xz_indices[0]])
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
        strips = candidate_strips(frame)
        for line, marker in zip(paths, strips):
            line.set_data([p.x for p in marker.points], [p.z for p in marker.points])
            _style(line, marker)
        for line in paths[len(strips):]:
            line.set_data([], [])
        return [*bodies, *paths]

    return draw


def _projection_view(fig, env, candidate_strips, dpi: int):
    """A matplotlib 3D projection following the root: capsules as strokes of their width, other geoms as points,
    the floor as a grid around the robot."""
    from implant_core.geometry import GeomPoser, robot_geoms

    ax = fig.add_axes((0, 0, 1, 1), projection="3d")
    shapes = [s for s in robot_geoms(env) if s.kind != "plane"]
    poser = GeomPoser(env)
    half = VIEW_WIDTH_M / 2
    points_per_m = FIGURE_INCHES[1] * 72 / (2 * half)
    ax.set_axis_off()
    ax.set_facecolor("#f4f6f4")
    ax.set_box_aspect((1, 1, 0.6))
    ax.view_init(elev=20, azim=-60)
    grid = [ax.plot([], [], [], color="#7f977f", linewidth=0.5)[0] for _ in range(2 * (int(2 * half) + 1))]
    bodies = [ax.plot([], [], [], solid_capstyle="round", color=s.rgba[:3],
                      linewidth=max(2 * s.size[0] * points_per_m, 1.0),
                      marker=None if s.kind in ("capsule", "cylinder") else "o",
                      markersize=max(2 * s.size[0] * points_per_m, 2.0))[0] for s in shapes]
    paths = [ax.plot([], [], [], linewidth=0.8)[0] for _ in range(64)]

    def draw(frame: Frame) -> list:
        poser.set_state(frame.qpos)
        x0, y0, _ = env.root_position(frame.qpos)
        ax.set_xlim(x0 - half, x0 + half)
        ax.set_ylim(y0 - half, y0 + half)
        ax.set_zlim(0.0, 1.2 * half)
        cells = np.arange(np.floor(x0 - half), np.floor(x0 - half) + 2 * half + 1)
        rows = np.arange(np.floor(y0 - half), np.floor(y0 - half) + 2 * half + 1)
        for k, line in enumerate(grid):
            if k < len(cells):
                line.set_data_3d([cells[k]] * 2, [y0 - half, y0 + half], [0.0, 0.0])
            elif k - len(cells) < len(rows):
                line.set_data_3d([x0 - half, x0 + half], [rows[k - len(cells)]] * 2, [0.0, 0.0])
        for shape, line in zip(shapes, bodies):
            if shape.kind in ("capsule", "cylinder"):
                a, b = poser.capsule_ends(shape)
                line.set_data_3d([a[0], b[0]], [a[1], b[1]], [a[2], b[2]])
            else:
                c = poser.data.geom_xpos[shape.index]
                line.set_data_3d([c[0]], [c[1]], [c[2]])
        strips = candidate_strips(frame)
        for line, marker in zip(paths, strips):
            line.set_data_3d([p.x for p in marker.points], [p.y for p in marker.points], [p.z for p in marker.points])
            _style(line, marker)
        for line in paths[len(strips):]:
            line.set_data_3d([], [], [])
        return [*grid, *bodies, *paths]

    return draw


def _mujoco_view(fig, env, candidate_strips, dpi: int):
    """MuJoCo's renderer (the process's MUJOCO_GL backend), a camera tracking the root, the candidates as lines.

    :raises SystemExit: with ``_NO_GL`` when the backend cannot make a context (the parent tries the next).
    """
    import mujoco

    width, height = int(FIGURE_INCHES[0] * dpi), int(FIGURE_INCHES[1] * dpi)
    model = env.model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as error:  # noqa: BLE001 - each backend fails its own way (ImportError, RuntimeError, ...)
        _fail(f"{type(error).__name__}: {error}", _NO_GL)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, env.free_joints[0].body) if env.free_joints else 1
    camera.trackbodyid = max(root, 0)
    # Far enough to see the whole robot: its geoms' span in the model's initial pose (the floor left out).
    mujoco.mj_forward(model, data)
    solid = [g for g in range(model.ngeom) if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
    span = float(np.ptp(data.geom_xpos[solid], axis=0).max() + 2 * model.geom_rbound[solid].max()) if solid else 1.0
    camera.distance, camera.elevation, camera.azimuth = max(2.0, 2.5 * span), -20.0, 135.0
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    image = ax.imshow(np.zeros((height, width, 3), dtype=np.uint8))

    def draw(frame: Frame) -> list:
        data.qpos[:] = frame.qpos
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera)
        scene = renderer.scene
        for marker in candidate_strips(frame):
            points = [np.array([p.x, p.y, p.z]) for p in marker.points]
            rgba = np.array([marker.color.r, marker.color.g, marker.color.b, marker.color.a], dtype=np.float32)
            for a, b in zip(points[:-1], points[1:]):
                if scene.ngeom >= scene.maxgeom:
                    break
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.zeros(9), rgba)
                mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, 4.0 if marker.scale.x > 0.02 else 1.5, a, b)
                scene.ngeom += 1
        image.set_data(renderer.render())
        return [image]

    return draw


def _style(line, marker) -> None:
    line.set_color((marker.color.r, marker.color.g, marker.color.b))
    line.set_alpha(marker.color.a)
    line.set_linewidth(2.0 if marker.scale.x > 0.02 else 0.8)


_FAILURE_FILE: Path | None = None


def _fail(reason: str, status: int) -> None:
    if _FAILURE_FILE is not None:
        _FAILURE_FILE.write_text(reason)
    raise SystemExit(status)


def _child_main(argv: list[str] | None = None) -> int:
    """The child process of the ``mujoco`` view (``python -m implant_recording.render``)."""
    import argparse

    global _FAILURE_FILE
    parser = argparse.ArgumentParser(prog="python -m implant_recording.render")
    parser.add_argument("bag")
    parser.add_argument("out")
    parser.add_argument("--fps", type=float, default=None)
    parser.add_argument("--start", type=float, default=0.0)
    parser.add_argument("--end", type=float, default=None)
    parser.add_argument("--every", type=int, default=1)
    parser.add_argument("--episode", type=int, default=None)
    parser.add_argument("--dpi", type=int, default=100)
    parser.add_argument("--failure", default=None, help="file for the reason of a failure")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    _FAILURE_FILE = Path(args.failure) if args.failure else None
    if not os.environ.get(_CHILD):
        os.environ[_CHILD] = "1"
    try:
        render(read_recording(args.bag), args.out, args.fps, args.start, args.end, args.every, args.episode,
               progress=not args.no_progress, dpi=args.dpi, view="mujoco")
    except (RenderError, ValueError) as error:
        _fail(str(error), 2)
    return 0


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


if __name__ == "__main__":
    raise SystemExit(_child_main())
