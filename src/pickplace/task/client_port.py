"""The TaskRunner's MotionPort on a real MotionClient (in process or over Zenoh)."""

from __future__ import annotations

from pickplace.comm.messages import GoalStatus
from pickplace.nodes.motion_client import GoalHandle, MotionClient
from pickplace.task.runner import Motion, Outcome, OutcomeStatus

LOST_CANCEL_TIMEOUT = 0.5  # [s] wall: how long a lost goal's best-effort cancel may wait
CANCEL_WAIT = 2.0  # [s] wall: for a canceled goal's final result


class ClientPort:
    """Sends each motion as an action goal and turns its result into an `Outcome`."""

    def __init__(self, client: MotionClient) -> None:
        self.client = client

    def start(self, motion: Motion) -> GoalHandle:
        """Send the motion's goal; returns its handle."""
        return self.client.send(motion.action, motion.goal)

    @staticmethod
    def _outcome(handle: GoalHandle) -> Outcome | None:
        if not handle.accepted:
            return Outcome(OutcomeStatus.REJECTED, handle.code, handle.reason)
        result = handle.result
        if result is None:
            return None
        return Outcome(OutcomeStatus.of(result.status), result.code, result.message)

    def poll(self, token: GoalHandle, timeout: float) -> Outcome | None:
        """The outcome if the goal ended within `timeout` [s] wall, else None."""
        if token.accepted and token.result is None:
            self.client.wait(token, timeout)
            if token.result is not None and token.result.status is GoalStatus.LOST:
                # the server may still run it (we only lost sight of it): cancel it, best
                # effort, so that a retry is not refused as BUSY
                self.client.cancel(token, timeout=LOST_CANCEL_TIMEOUT)
        return self._outcome(token)

    def cancel(self, token: GoalHandle) -> Outcome:
        """Cancel the goal and wait (bounded) for its final outcome."""
        if token.accepted and token.result is None:
            self.client.cancel(token)
            self.client.wait(token, CANCEL_WAIT)
        return self._outcome(token) or Outcome(OutcomeStatus.LOST, token.code, "no result")

    def now(self) -> float:
        """[s] the robot's simulated time from the last joint state."""
        state = self.client.last_state
        return state.t if state is not None else 0.0
