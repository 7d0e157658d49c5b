"""One move over Zenoh: a robot in another process, and a client here that commands it.

    python examples/move_over_zenoh.py [--speed 4] [--port 0]

The script starts `pickplace robot` on loopback (a free port unless --port), connects a
Zenoh session to it, sends one MoveTo goal, prints the feedback and the result, and stops
the robot. Everything stays on 127.0.0.1.
"""

import argparse
import socket
import subprocess
import sys

from pickplace import Keys, MotionClient
from pickplace.comm.messages import ActionName, Feedback, GoalStatus, MoveToGoal
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.nodes.motion_client import GoalHandle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--speed", type=float, default=4.0, help="robot's simulated s per wall s")
parser.add_argument("--port", type=int, default=0, help="robot's port on 127.0.0.1 (0: free)")
args = parser.parse_args()


def free_port() -> int:
    """A loopback TCP port that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


endpoint = f"tcp/127.0.0.1:{args.port or free_port()}"
robot = subprocess.Popen(
    [sys.executable, "-m", "pickplace", "robot", "--listen", endpoint, "--speed", str(args.speed)]
)
try:
    # this side listens on loopback too (a peer without listen endpoints listens nowhere)
    options = ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=(endpoint,))
    with ZenohBus(options) as bus:
        printed = [float("-inf")]  # [s] simulated time of the last line printed

        def show(handle: GoalHandle, feedback: Feedback) -> None:
            if feedback.t - printed[0] >= 0.5:  # feedback comes every tick; print a few
                printed[0] = feedback.t
                print(f"  t = {feedback.t:5.2f} s, {feedback.distance * 100:5.1f} cm to go")

        with MotionClient(bus, Keys("crane"), on_feedback=show) as client:
            if not client.wait_for_server(timeout=30.0):  # the robot imports, then listens
                sys.exit("the robot did not come up within 30 s")
            client.acquire_lease()  # the robot takes goals from its lease holder only
            goal = MoveToGoal(tolerance=0.01, timeout=10.0, position=(0.4, 0.1, 0.1), yaw=0.0)
            handle = client.send(ActionName.MOVE_TO, goal)
            print(f"goal accepted: {handle.accepted} ({handle.reason})")
            result = client.wait(handle, timeout=30.0)
            assert result is not None, "no result within 30 s"
            print(f"result: {result.status.value}, {result.final_error * 1000:.1f} mm from target")
            sys.exit(0 if result.status is GoalStatus.SUCCEEDED else 1)
finally:
    robot.terminate()  # SIGTERM: the robot closes its Zenoh session and exits
    robot.wait(timeout=10)
