"""CLASP live: a recorded stream (a v1 log folder or a ROS bag) replayed into a LiveEstimator in
the order it was recorded, frames and joint samples interleaved by timestamp, printing the belief
after each update that a contact (or a free motion) causes.

    python examples/live_from_bag.py LOG [--particles N] [--method M] [--realtime] [--mask-topic T --urdf NAME]

``--realtime`` sleeps so that items arrive as their stamps say (default: as fast as possible).

A ROS 2 node would wrap the same object; every callback only converts a message and hands it on
(a sketch, not run here — no ROS in this project):

    class ClaspNode(rclpy.node.Node):
        def __init__(self):
            super().__init__("clasp")
            robot = RobotModel.load("iiwa14")
            self.live = LiveEstimator(load_prior("pssnet", "pssnet_aab"), MaskSegmenter(), robot,
                                      LiveConfig(particles=30))
            self.intrinsics = None          # from camera_info
            self.tf = tf2_ros.Buffer()      # filled by a tf2_ros.TransformListener (/tf, /tf_static)
            self.create_subscription(CameraInfo, "/camera/depth/camera_info", self.on_info, 1)
            depth = message_filters.Subscriber(self, Image, "/camera/depth/image_raw")
            mask = message_filters.Subscriber(self, Image, "/camera/mask")
            message_filters.ApproximateTimeSynchronizer([depth, mask], 5, 0.02).registerCallback(self.on_image)
            self.create_subscription(JointState, "/joint_states", self.on_joints, 100)

        def on_info(self, msg):             # CameraInfo → CameraIntrinsics (K; undistort as io.bag does)
            self.intrinsics = CameraIntrinsics(msg.width, msg.height, msg.k[0], msg.k[4], msg.k[2], msg.k[5])

        def on_image(self, depth_msg, mask_msg):  # Image (+ tf at its stamp) → RGBDFrame
            T = self.tf.lookup_transform("world", depth_msg.header.frame_id, depth_msg.header.stamp)
            self.live.add(RGBDFrame(stamp_s(depth_msg), depth_m(depth_msg), self.intrinsics,
                                    matrix(T), mask=labels(mask_msg)))

        def on_joints(self, msg):           # JointState → JointSample in the robot's joint order
            order = [msg.name.index(n) for n in self.live.robot.joint_names]
            report = self.live.add(JointSample(stamp_s(msg), np.take(msg.position, order),
                                               np.take(msg.effort, order)))
            if report is not None:          # a contact or a free motion updated the belief
                self.publish_belief(self.live.estimator.mean_occupancy())

Heavy updates (a CLASP projection takes seconds) belong on a worker thread fed by a queue, so
that the callbacks keep up with the topics.
"""

from __future__ import annotations

import argparse
import heapq
import time
from pathlib import Path

from clasp_perception import registry
from clasp_perception.clasp.groundtruth import GroundTruth
from clasp_perception.clasp.live import LiveConfig, LiveEstimator
from clasp_perception.io import open_log
from clasp_perception.io.bag import BagOptions
from clasp_perception.perception.segmentation import default_segmenter_name
from clasp_perception.priors.interface import load_prior
from clasp_perception.robot.sweep import log_joint_samples, log_robot_model


def stream(reader, robot):
    """The reader's frames and (with a robot) its joint samples in the robot's joint order, merged
    by timestamp, lazily: (t, item)."""
    frames = ((f.t, 0, f) for f in reader.frames())
    joints = ((s.t, 1, s) for s in (log_joint_samples(reader, robot) if robot is not None else ()))
    for t, _, item in heapq.merge(frames, joints, key=lambda x: (x[0], x[1])):
        yield t, item


def describe(live: LiveEstimator, report) -> str:
    est = live.estimator
    kind = "contact" if report.contact else ("free motion" if report.measurement is not None else "late frame")
    line = f"{kind:>11} (measurement {report.measurement}): {report.accepted}/{len(est.accepted)} particles accepted"
    if est.scene.has_groundtruth and est.accepted.any():
        line += f", mean Chamfer {100 * est.chamfer()[est.accepted.numpy()].mean():.2f} cm"
    for object_id, mean in est.mean_occupancy().items():
        line += f", obj_{object_id} {int((mean.values > 0.5).sum()) if mean is not None else 0} voxels > 0.5"
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", default=Path(__file__).parent / "shallow_box_log")
    parser.add_argument("--particles", type=int, default=8)
    parser.add_argument("--method", default="clasp")
    parser.add_argument("--checkpoint", default="pssnet_aab")
    parser.add_argument("--realtime", action="store_true", help="sleep to match the stamps")
    parser.add_argument("--mask-topic", default=None)
    parser.add_argument("--urdf", default=None, help="a shipped robot, for a bag")
    args = parser.parse_args()

    reader = open_log(args.log, BagOptions(mask_topic=args.mask_topic, urdf=args.urdf))
    meta = reader.meta
    robot, threshold = None, 2.0
    if meta.robot is not None and meta.has_joints:
        robot = log_robot_model(reader)  # as clasp run finds it: the log's URDF, a bag's --urdf or its description
        threshold = meta.robot.contact_torque_threshold
    prior = load_prior("pssnet", args.checkpoint).eval().requires_grad_(False)
    config = LiveConfig(method=args.method, particles=args.particles, torque_threshold=threshold)
    segmenter = registry.load("segmenters", default_segmenter_name(reader))()
    live = LiveEstimator(prior, segmenter, robot, config, GroundTruth.from_log(reader))

    wall0 = t0 = None
    for t, item in stream(reader, robot):
        if args.realtime:
            wall0, t0 = (time.perf_counter(), t) if wall0 is None else (wall0, t0)
            time.sleep(max(0.0, (t - t0) - (time.perf_counter() - wall0)))
        report = live.add(item)
        if report is not None:
            print(f"t={t:7.3f} s {describe(live, report)}")
    report = live.finish()
    if report is not None:
        print(f"end of stream {describe(live, report)}")
    if not live.started:  # no robot measurement in the stream: the vision-only belief
        live.start()
        print(f"vision only: {int(live.estimator.accepted.sum())} particles")
    for note in live.notes + live.estimator.scene.notes:
        print("note:", note)


if __name__ == "__main__":
    main()
