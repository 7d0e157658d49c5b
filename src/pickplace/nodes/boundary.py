"""The network boundary of `pickplace robot`: only the action interface leaves the process.

The robot node, the motion server and the lease keeper share an in-process `LocalBus`; their
link (joint commands, gripper commands, the joint state the server steps goals with) never
touches the network. This bridge carries exactly:
- in, as requests: each action's send_goal, cancel and get_result, the world request and the
  lease request, answered by the local servers (a refusal passes on as it is);
- out, as topics: the read-only state stream (joint state, each action's feedback and result);
- liveliness: the clients' tokens in (so the server can abort a vanished client's goal and
  refuse a tokenless one), the server's and the lease holder's tokens out.
Nothing else is subscribed on the network side, so a peer that puts a joint command, a
gripper command or a forged joint state there reaches nobody.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from pickplace.comm.bus import Bus, Closeable, Keys, Message
from pickplace.comm.local_bus import LocalBus
from pickplace.comm.messages import (
    ActionName,
    CancelRequest,
    Feedback,
    GoalRequest,
    JointState,
    LeaseRequest,
    Result,
    ResultRequest,
    WorldRequest,
)


def bridged_requests(keys: Keys) -> list[tuple[str, type]]:
    """(key, request type) of every request the network may make of the robot."""
    requests: list[tuple[str, type]] = []
    for name in ActionName:
        requests += [
            (keys.action(name.value, "send_goal"), GoalRequest),
            (keys.action(name.value, "cancel"), CancelRequest),
            (keys.action(name.value, "get_result"), ResultRequest),
        ]
    return [*requests, (keys.world, WorldRequest), (keys.lease, LeaseRequest)]


def bridged_topics(keys: Keys) -> list[tuple[str, type]]:
    """(key, message type) of the state stream the robot publishes to the network."""
    topics: list[tuple[str, type]] = [(keys.joint_state, JointState)]
    for name in ActionName:
        topics += [
            (keys.action(name.value, "feedback"), Feedback),
            (keys.action(name.value, "result"), Result),
        ]
    return topics


class NetworkBoundary:
    """Bridges `local` (the robot side) and `network` (Zenoh); close it before both buses."""

    def __init__(self, local: LocalBus, network: Bus, keys: Keys) -> None:
        self.local = local
        self.network = network
        self.keys = keys
        self._lock = threading.Lock()  # token bookkeeping: callbacks come on Zenoh's threads
        self._inbound_tokens: dict[str, Closeable] = {}
        self._outbound_tokens: dict[str, Closeable] = {}
        self._declaring: dict[str, bool] = {}  # key -> vanished meanwhile
        self._handles: list[Closeable] = []
        for key, kind in bridged_topics(keys):
            self._handles.append(local.subscribe(key, kind, self._publisher(key)))
        for key, kind in bridged_requests(keys):
            self._handles.append(network.serve(key, kind, self._forwarder(key)))
        self._handles.append(network.watch_tokens(keys.clients_alive, self._client_token))
        for pattern in (keys.server_alive, keys.lease_holders):
            self._handles.append(local.watch_tokens(pattern, self._robot_token))

    def _publisher(self, key: str) -> Callable[[Any], None]:
        def forward(message: Message) -> None:
            self.network.publish(key, message)

        return forward

    def _forwarder(self, key: str) -> Callable[[Any], Message]:
        def forward(request: Message) -> Message:
            return self.local.answer(key, request)

        return forward

    def _client_token(self, key: str, alive: bool) -> None:
        self._mirror(self.local, self._inbound_tokens, key, alive)

    def _robot_token(self, key: str, alive: bool) -> None:
        self._mirror(self.network, self._outbound_tokens, key, alive)

    def _mirror(self, target: Bus, held: dict[str, Closeable], key: str, alive: bool) -> None:
        """Declare or drop the copy of token `key` on `target`.

        The declaring happens outside the lock: on the local bus it calls the nodes' watchers
        inline, and they take their own locks, which a node may hold while it declares a
        token that comes back here (the lease holder's). A token that vanishes while its copy
        is being declared is dropped right after.
        """
        token: Closeable | None = None
        with self._lock:
            if alive:
                if key in held or key in self._declaring:
                    return
                self._declaring[key] = False
            elif key in self._declaring:
                self._declaring[key] = True  # gone before its copy exists: drop it after
                return
            else:
                token = held.pop(key, None)
        if not alive:
            if token is not None:
                token.close()
            return
        token = target.declare_token(key)
        with self._lock:
            vanished = self._declaring.pop(key)
            if not vanished:
                held[key] = token
        if vanished:
            token.close()

    def close(self) -> None:
        """Stop bridging; the mirrored tokens go."""
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
        with self._lock:
            tokens = [*self._inbound_tokens.values(), *self._outbound_tokens.values()]
            self._inbound_tokens.clear()
            self._outbound_tokens.clear()
        for token in tokens:
            token.close()
