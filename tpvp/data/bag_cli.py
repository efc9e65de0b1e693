"""``tpvp import-bag``: a depth camera's frames from a ROS bag or MCAP file into a frames directory.

Reads the depth images, the CameraInfo and the TF tree of a recording (:mod:`tpvp.data.bags`),
writes them as a frames directory (:mod:`tpvp.data.frames_dir`), prints one line per frame and a
summary, and with ``--fuse`` writes the frames' fused surface (:func:`tpvp.fusion.fuse_frames`) as
a point cloud.
"""

from __future__ import annotations

import argparse

from tpvp.data.bags import DEFAULT_TF_TOLERANCE, format_stamp, read_bag
from tpvp.data.frames_dir import write_frames


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "import-bag", help="read depth frames from a ROS 1 / ROS 2 bag or an MCAP file into a frames directory",
        description="Read a depth camera's images, CameraInfo and TF tree from a ROS 1 bag, a ROS 2 bag "
        "or an MCAP file, write them as a frames directory and print one line per frame.",
    )
    parser.add_argument("bag", metavar="BAG", help="a .bag file, a rosbag2 directory, or a .mcap / .db3 file")
    parser.add_argument("--depth-topic", required=True, help="sensor_msgs/Image depth topic (16UC1, mono16, 32FC1)")
    parser.add_argument("--info-topic", required=True, help="sensor_msgs/CameraInfo topic of the depth camera")
    parser.add_argument("--camera-frame", help="the camera's OPTICAL frame (z forward); default: the images' "
                        "header.frame_id")
    parser.add_argument("--world-frame", help="frame the poses are in; default: the root of the camera's TF tree")
    parser.add_argument("--every", type=int, default=1, metavar="N", help="take every N-th image (default 1)")
    parser.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    parser.add_argument("--depth-scale", type=float, metavar="S",
                        help="metres per image unit (default 0.001 for 16-bit, 1 for float images)")
    parser.add_argument("--max-range", type=float, metavar="M", help="the camera's largest valid depth, metres")
    parser.add_argument("--tf-tolerance", type=float, default=DEFAULT_TF_TOLERANCE, metavar="SECONDS",
                        help=f"how far a stamp may lie outside the TF samples (default {DEFAULT_TF_TOLERANCE:g} s)")
    parser.add_argument("--out", required=True, metavar="DIR", help="the frames directory to write (new or empty)")
    parser.add_argument("--fuse", metavar="FILE.ply", help="also fuse the frames into one surface and write its points")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = read_bag(args.bag, depth_topic=args.depth_topic, info_topic=args.info_topic,
                      camera_frame=args.camera_frame, world_frame=args.world_frame, max_frames=args.max_frames,
                      every=args.every, depth_scale=args.depth_scale, max_range=args.max_range,
                      tf_tolerance=args.tf_tolerance)
    manifest = write_frames(result.frames, args.out)
    print(f"{'#':>4} {'stamp s':>20} {'frame':<12} {'valid px':>9}  position m ({result.world_frame})")
    for i, (frame, stamp) in enumerate(zip(result.frames, result.stamps)):
        x, y, z = frame.pose.position
        print(f"{i:>4} {format_stamp(stamp):>20} {frame.pose.id:<12} {int(frame.valid.sum()):>9}  "
              f"{x:+.4f} {y:+.4f} {z:+.4f}")
    for s in result.skipped:
        print(f"skipped image {s.index} at {format_stamp(s.stamp)} s: {s.reason}")
    print(f"wrote {len(result.frames)} frames of {result.camera_frame!r} in {result.world_frame!r} to {manifest}; "
          f"skipped {len(result.skipped)}")
    if args.fuse:
        from tpvp.data.readers import write_cloud
        from tpvp.fusion import fuse_frames

        fused = fuse_frames(result.frames)
        write_cloud(args.fuse, fused.points)
        print(f"fused {len(fused.points)} points into {args.fuse}")
    return 0
