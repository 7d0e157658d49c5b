"""Write recording/data/ros2_jazzy_types.json: the recordings' ROS 2 message definitions.

Run with the test extra installed (it needs rosbags): `.venv/bin/python tools/ros2_types.py`.
The definitions (ros2msg text with every nested type, as rosbag2 stores them) are rosbags'
own for ROS 2 Jazzy; tests/test_mcap_recording.py checks the shipped file against them.
"""

from __future__ import annotations

import json
from pathlib import Path

from rosbags.typesys import Stores, get_typestore

TYPES = (
    "std_msgs/msg/String",
    "sensor_msgs/msg/JointState",
    "tf2_msgs/msg/TFMessage",
    "visualization_msgs/msg/MarkerArray",
)
TARGET = Path(__file__).parent.parent / "src/pickplace/recording/data/ros2_jazzy_types.json"


def definitions() -> dict[str, str]:
    """{type: ros2msg definition} of TYPES from rosbags' ROS 2 Jazzy type store."""
    store = get_typestore(Stores.ROS2_JAZZY)
    return {kind: store.generate_msgdef(kind, ros_version=2)[0] for kind in TYPES}


if __name__ == "__main__":
    TARGET.write_text(json.dumps(definitions(), indent=1, sort_keys=True) + "\n", "utf-8")
    print(f"wrote {TARGET}")
