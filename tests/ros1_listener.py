"""A ROS 1 subscriber for the tests, independent of vvstrack: records what the node publishes.

    python ros1_listener.py OUT.json PREFIX CHILD_FRAME

Subscribes to PREFIX/pose, PREFIX/pose_with_covariance, PREFIX/joint_states, PREFIX/status and /tf
with rospy and Debian's message classes, looks every pose up in a tf2_ros buffer at its stamp, and
writes everything to OUT.json when it receives SIGINT (or after 120 s).
"""

from __future__ import annotations

import json
import signal
import sys
import threading

sys.path.append("/usr/lib/python3/dist-packages")  # Debian's ROS 1 packages, after the environment's own

import rospy  # noqa: E402
import tf2_ros  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402


def stamp(header: object) -> int:
    return header.stamp.secs * 1_000_000_000 + header.stamp.nsecs  # type: ignore[attr-defined]


def main() -> None:
    out, prefix, child = sys.argv[1], sys.argv[2], sys.argv[3]
    rospy.init_node("vvstrack_test_listener", disable_signals=True)
    buffer = tf2_ros.Buffer(cache_time=rospy.Duration(600))
    tf2_ros.TransformListener(buffer)
    lock = threading.Lock()
    record: dict[str, list] = {"pose": [], "pose_cov": [], "joints": [], "status": [], "tf": []}

    def pose(message: PoseStamped) -> None:
        p, o = message.pose.position, message.pose.orientation
        with lock:
            record["pose"].append([stamp(message.header), message.header.frame_id, p.x, p.y, p.z, o.x, o.y, o.z, o.w])

    def pose_cov(message: PoseWithCovarianceStamped) -> None:
        with lock:
            record["pose_cov"].append([stamp(message.header), list(message.pose.covariance)])

    def joints(message: JointState) -> None:
        with lock:
            record["joints"].append([stamp(message.header), list(message.name), list(message.position)])

    def status(message: DiagnosticArray) -> None:
        values = {v.key: v.value for v in message.status[0].values}
        with lock:
            record["status"].append([stamp(message.header), message.status[0].level, values])

    def tf(message: TFMessage) -> None:
        with lock:
            for t in message.transforms:
                record["tf"].append([stamp(t.header), t.header.frame_id, t.child_frame_id])

    rospy.Subscriber(f"{prefix}/pose", PoseStamped, pose, queue_size=1000)
    rospy.Subscriber(f"{prefix}/pose_with_covariance", PoseWithCovarianceStamped, pose_cov, queue_size=1000)
    rospy.Subscriber(f"{prefix}/joint_states", JointState, joints, queue_size=1000)
    rospy.Subscriber(f"{prefix}/status", DiagnosticArray, status, queue_size=1000)
    rospy.Subscriber("/tf", TFMessage, tf, queue_size=1000)
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    print("listening", flush=True)
    done.wait(120.0)
    with lock:
        lookups = []
        for stamp_ns, frame_id, *_ in record["pose"]:
            at = rospy.Time(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
            t = buffer.lookup_transform(frame_id, child, at, rospy.Duration(1.0)).transform
            lookups.append([stamp_ns, t.translation.x, t.translation.y, t.translation.z,
                            t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w])  # fmt: skip
        record["lookups"] = lookups
        with open(out, "w") as handle:
            json.dump(record, handle)
    rospy.signal_shutdown("done")


if __name__ == "__main__":
    main()
