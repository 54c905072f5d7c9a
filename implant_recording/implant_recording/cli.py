"""``implant-bag info | report | render | play``: replay and analysis of recorded runs (see docs/recording.md)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from implant_recording.reader import BagError, read_recording
from implant_recording.render import VIEWS
from implant_recording.report import format_report, write_report
from implant_recording.summary import format_info, info


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:  # `implant-bag info ... | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(prog="implant-bag", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_info = sub.add_parser("info", help="size, duration, topics, types, counts, run metadata (as ros2 bag info)")
    p_info.add_argument("bag")
    p_info.add_argument("--json", action="store_true", help="print the summary as JSON (for scripts)")
    p_report = sub.add_parser("report", help="returns, planning latency, noise statistics; JSON, CSV and PNG")
    p_report.add_argument("bag")
    p_report.add_argument("--out", help="output folder (default: <bag folder>/report)")
    p_render = sub.add_parser("render", help="a view of every recorded step (robot, candidates, text) as an .mp4 "
                                             "or .gif: planar robots from the side, 3D ones in 3D")
    p_render.add_argument("bag")
    p_render.add_argument("--out", required=True, help="the video: run.mp4 or run.gif")
    p_render.add_argument("--fps", type=float, default=None, help="frames per second (default: real time)")
    p_render.add_argument("--start", type=float, default=0.0, help="first sim second (from the first state)")
    p_render.add_argument("--end", type=float, default=None, help="last sim second")
    p_render.add_argument("--every", type=int, default=1, help="draw every N-th recorded step")
    p_render.add_argument("--episode", type=int, default=None, help="only this episode")
    p_render.add_argument("--view", choices=VIEWS, default="auto", help="side (matplotlib, planar robots), mujoco "
                          "(MuJoCo's renderer: EGL or OSMesa), projection (matplotlib 3D); auto: side for a planar "
                          "robot, else mujoco where OpenGL works, else projection")
    p_render.add_argument("--no-progress", action="store_true")
    p_play = sub.add_parser("play", help="republish onto ROS topics at recorded timing")
    p_play.add_argument("bag")
    p_play.add_argument("--rate", type=float, default=1.0)
    p_play.add_argument("--loop", action="store_true")
    p_play.add_argument("--topics", nargs="*", default=None)
    args = parser.parse_args(argv)
    try:
        recording = read_recording(args.bag)
    except BagError as error:
        print(f"implant-bag: {error}", file=sys.stderr)
        return 2
    if recording.damage:
        print(f"warning: {recording.damage}", file=sys.stderr)
    if args.command == "info":
        summary = info(recording)
        print(json.dumps(summary, indent=2) if args.json else format_info(summary))
        sys.stdout.flush()
    elif args.command == "report":
        out = Path(args.out) if args.out else recording.path.parent / "report"
        result = write_report(recording, out)
        print(format_report(result))
        if not result["episodes"]:
            print(f"implant-bag report: {recording.path} holds no episode step (sim/episode_step): returns and "
                  f"episodes are empty", file=sys.stderr)
        print(f"report written to {out}")
    elif args.command == "render":
        from implant_recording.render import RenderError, render

        try:
            frames = render(recording, args.out, args.fps, args.start, args.end, args.every, args.episode,
                            progress=not args.no_progress, view=args.view)
        except RenderError as error:
            print(f"implant-bag: {error}", file=sys.stderr)
            return 2
        if frames.note:
            print(f"implant-bag render: {frames.note}", file=sys.stderr)
        print(f"rendered {frames} frames to {args.out} ({frames.view} view)")
    else:
        import rclpy

        from implant_recording.player import play
        from implant_ros.runner import ensure_localhost_discovery

        ensure_localhost_discovery()
        rclpy.init()
        node = rclpy.create_node("implant_bag_play")
        try:
            print(f"played {play(recording, args.rate, args.loop, args.topics, node)} messages")
        except KeyboardInterrupt:
            pass
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
