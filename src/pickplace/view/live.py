"""The live 3D view in the browser: `demo --view` (viser, Pinocchio's ViserVisualizer).

A `LiveView` is a RunObserver: on the tick path it only appends the joint state to its
history (a few microseconds, under a lock), so it cannot slow the simulation; a render
thread draws at RENDER_HZ whatever time the page shows: the latest one while "follow live"
is on, else the slider's. The page shows the arm loaded from the project's own URDF, the
table, the bricks coloured by status with the goal outlines, the end effector's trail,
the task's state and brick, plots of joints 1-3 (actual and reference) and their torques,
a time slider over what has happened so far, and a Cancel button (the task cancels as on
Ctrl-C: a held brick is set down, the arm rests).

viser serves its own web client from its wheel (no network beyond the socket it binds,
127.0.0.1 by default); if the port is taken it tries the next ones, and `url` says which.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import math
import socket
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from pickplace.comm.messages import JointState
from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick, cube_edges
from pickplace.model.description import RobotDescription
from pickplace.model.urdf import to_urdf
from pickplace.recording.replay import Replay
from pickplace.task.brick_tracker import BrickTracker

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
RENDER_HZ = 20.0  # [1/s] scene updates
PLOT_PERIOD = 1.0  # [s] wall between plot updates
PLOT_POINTS = 400  # samples per plot (the history decimated)
TRAIL_POINTS = 300  # segments of the ee trail at most
TABLE = ((-0.2, 0.6), (-0.55, 0.55))  # [m] x and y extent of the table drawn
STATUS_RGB: Mapping[str, tuple[int, int, int]] = {
    "pending": (242, 140, 26),  # orange
    "held": (51, 115, 242),  # blue
    "placed": (51, 179, 64),  # green
    "failed": (217, 38, 38),  # red
    "skipped": (140, 140, 140),  # grey
}
GOAL_RGB = (26, 153, 51)
TRAIL_RGB = (220, 40, 40)
CAMERA_POSITION = (1.05, -1.0, 0.75)  # [m] where the page's camera starts
CAMERA_TARGET = (0.2, 0.0, 0.2)  # [m] and what it looks at
PLOT_SCALES: Any = {"x": {"time": False}}  # simulated seconds, not dates


@dataclass(frozen=True)
class ViewOptions:
    """Where the page is served."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT


def pinocchio_q(model: Any, q: Sequence[float] | np.ndarray) -> np.ndarray:
    """Our joint angles [rad] as a configuration of a model built from our URDF (a
    `continuous` joint there is a unit complex number, cos and sin)."""
    out = pin.neutral(model)
    for i, angle in zip(range(1, model.njoints), q, strict=True):
        j = model.joints[i]
        if j.nq == 2:
            out[j.idx_q : j.idx_q + 2] = (math.cos(angle), math.sin(angle))
        else:
            out[j.idx_q] = angle
    return out


def nearest_index(times: Sequence[float], t: float) -> int:
    """Index of the moment in `times` (sorted, not empty) nearest `t` [s]. Not the last at
    or before `t`: the ticks' times carry rounding (2.5000000000000018 for 2.50), so that
    one would be the tick before the time the page shows, typed back into the slider."""
    i = bisect.bisect_left(times, t)
    if i == len(times) or (i > 0 and t - times[i - 1] <= times[i] - t):
        return max(0, i - 1)
    return i


def _wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


def _edges(brick: Brick) -> np.ndarray:
    """(12, 2, 3) the edges of a brick's cube in the base frame [m]."""
    c, s = math.cos(brick.yaw), math.sin(brick.yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return cube_edges(brick.size).reshape(12, 2, 3) @ R.T + np.array(brick.position)


def _check_host(host: str) -> None:
    """ConfigError unless this machine can listen on `host` (viser would retry port after
    port on an address it can never bind, and never say so)."""
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
        family, _, _, _, address = infos[0]
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.bind(address)
    except OSError as exc:
        why = exc.strerror or str(exc)
        raise ConfigError(f"--view-host {host}: cannot listen there: {why}") from None


class LiveView:
    """The page of one run; a RunObserver. `close()` stops the server."""

    def __init__(
        self,
        description: RobotDescription,
        options: ViewOptions = ViewOptions(),
        cancel: threading.Event | None = None,
    ) -> None:
        try:
            import viser
            from pinocchio.visualize import ViserVisualizer
        except ImportError as exc:
            raise ConfigError(
                f"--view needs the view extra: pip install 'pickplace[view]' ({exc})"
            ) from None
        self._arm = Arm(description)  # FK for the trail and the carried brick
        self._cancel = cancel
        self._lock = threading.Lock()
        self._t: list[float] = []  # [s] history, one entry a recorded joint state
        self._q: list[tuple[float, ...]] = []
        self._q_ref: list[tuple[float, ...]] = []
        self._tau: list[tuple[float, ...]] = []
        self._ee: list[np.ndarray] = []
        self._bricks_t: list[float] = []  # when the bricks changed, and how they were then
        self._bricks_at: list[tuple[tuple[Brick, ...], tuple[str, ...]]] = []
        self._states: list[tuple[float, str]] = []  # [s], "PICK b1"
        self._tracker = BrickTracker(self._arm)
        self._status: dict[str, str] = {}
        self.finished = False
        _check_host(options.host)
        try:
            # viser prints a banner of its own (verbose or not): our one line says the URL
            with contextlib.redirect_stdout(io.StringIO()):
                self.server = viser.ViserServer(host=options.host, port=options.port, verbose=False)
        except OSError as exc:
            raise ConfigError(
                f"--view: cannot serve on {options.host}:{options.port}: {exc}"
            ) from None
        # never a public tunnel: viser's Share button (and its websocket message, which any
        # page visitor can send) would open one to an outside server; hide it, and refuse it
        self.server.gui.configure_theme(show_share_button=False)
        self.server.request_share_url = _no_share_url  # type: ignore[method-assign]
        host = f"[{options.host}]" if ":" in options.host else options.host  # IPv6 in a URL
        self.url = f"http://{host}:{self.server.get_port()}"
        scene, gui = self.server.scene, self.server.gui
        scene.set_up_direction("+z")
        # looking at the workspace from the front left, as the scene figure does
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_TARGET
        urdf = to_urdf(description)
        model = pin.buildModelFromXML(urdf)
        visual = pin.buildGeomFromUrdfString(model, urdf, pin.GeometryType.VISUAL)
        self._model = model
        self._viz = ViserVisualizer(model, visual, visual)
        self._viz.initViewer(viewer=self.server)
        self._viz.loadViewerModel(rootNodeName="arm", visual_color=[0.3, 0.3, 0.35, 1.0])
        self._viz.display(pinocchio_q(model, description.rest_q))
        (x0, x1), (y0, y1) = TABLE
        scene.add_box(
            "/table",
            color=(225, 225, 220),
            dimensions=(x1 - x0, y1 - y0, 0.01),
            position=(0.5 * (x0 + x1), 0.5 * (y0 + y1), -0.005),
        )
        self._boxes: dict[str, Any] = {}
        self._shown_bricks: tuple[tuple[Brick, ...], tuple[str, ...]] | None = None
        self._state_md = gui.add_markdown("**state**: waiting for the task")
        self._follow = gui.add_checkbox("Follow live", initial_value=True)
        self._slider = gui.add_slider("time [s]", min=0.0, max=0.02, step=0.02, initial_value=0.0)
        self._play = gui.add_checkbox("Play", initial_value=False, visible=False)
        self._show_arm = gui.add_checkbox("Show arm", initial_value=True)
        self._replay = False
        self._cancel_button = gui.add_button("Cancel task", visible=cancel is not None)
        self._joints_plot = gui.add_uplot(
            data=(np.zeros(2),) * 7,
            series=(
                {"label": "t [s]"},
                {"label": "q1", "stroke": "#1f77b4", "width": 1.5},
                {"label": "q1 ref", "stroke": "#1f77b4", "dash": (4, 4), "width": 1},
                {"label": "q2", "stroke": "#d62728", "width": 1.5},
                {"label": "q2 ref", "stroke": "#d62728", "dash": (4, 4), "width": 1},
                {"label": "q3", "stroke": "#2ca02c", "width": 1.5},
                {"label": "q3 ref", "stroke": "#2ca02c", "dash": (4, 4), "width": 1},
            ),
            title="joints 1-3 [rad]",
            scales=PLOT_SCALES,
            aspect=1.6,
        )
        self._torque_plot = gui.add_uplot(
            data=(np.zeros(2),) * 4,
            series=(
                {"label": "t [s]"},
                {"label": "tau1", "stroke": "#1f77b4", "width": 1.5},
                {"label": "tau2", "stroke": "#d62728", "width": 1.5},
                {"label": "tau3", "stroke": "#2ca02c", "width": 1.5},
            ),
            title="torques 1-3 [N m]",
            scales=PLOT_SCALES,
            aspect=1.6,
        )

        @self._slider.on_update
        def _(event: Any) -> None:
            if event.client is not None:  # the user moved it: stop following, playing
                self._follow.value = False  # type: ignore[misc]  # viser has a setter
                self._play.value = False  # type: ignore[misc]

        @self._show_arm.on_update
        def _(event: Any) -> None:
            self._viz.displayVisuals(bool(self._show_arm.value))

        @self._cancel_button.on_click
        def _(event: Any) -> None:
            if self._cancel is not None and not self.finished:
                self._cancel.set()
                self._state_md.content = "**cancel requested**: setting down, resting"

        self._stop = threading.Event()
        self._render_thread = threading.Thread(target=self._render_loop, name="view", daemon=True)
        self._render_thread.start()

    # -- RunObserver: cheap, on the tick path ------------------------------------------------

    def start(self, t: float, bricks: Sequence[Brick], goals: Sequence[Brick]) -> None:
        """Draw the goals; the bricks as they start."""
        for goal in goals:
            self.server.scene.add_line_segments(
                f"/goals/{goal.name}", _edges(goal), GOAL_RGB, thickness=0.002
            )
        with self._lock:
            self._tracker = BrickTracker(self._arm, bricks)
            self._status = {b.name: "pending" for b in bricks}
            self._keep_bricks(t)

    def _keep_bricks(self, t: float) -> None:
        # a transition can come after joint states stamped later: keep the times sorted
        t = max(t, self._bricks_t[-1]) if self._bricks_t else t
        held = self._tracker.held
        bricks = self._tracker.snapshot()
        statuses = tuple("held" if b.name == held else self._status[b.name] for b in bricks)
        self._bricks_t.append(t)
        self._bricks_at.append((bricks, statuses))

    def joint_state(self, state: JointState) -> None:
        """Append to the history (and the bricks' when one moved)."""
        with self._lock:
            self._t.append(state.t)
            self._q.append(state.q)
            self._q_ref.append(state.q_ref)
            self._tau.append(state.tau)
            if self._tracker.update(state):
                self._keep_bricks(state.t)

    def task_state(self, t: float, state: str, brick: str, statuses: Mapping[str, str]) -> None:
        """The state shown, and the bricks' colours."""
        with self._lock:
            self._states.append((t, f"{state.upper()} {brick}".strip()))
            self._status.update(statuses)
            self._keep_bricks(t)

    def robot_tick(self, state: JointState, bricks: tuple[Brick, ...]) -> None:
        """`pickplace robot --view`: one tick and the robot's own world (no task there)."""
        with self._lock:
            self._t.append(state.t)
            self._q.append(state.q)
            self._q_ref.append(state.q_ref)
            self._tau.append(state.tau)
            last = self._bricks_at[-1][0] if self._bricks_at else None
            if bricks != last:
                statuses = tuple("held" if b.name == state.held else "pending" for b in bricks)
                self._bricks_t.append(state.t)
                self._bricks_at.append((bricks, statuses))
                if not self._states:
                    self._states.append((state.t, "ROBOT (no task here)"))

    def show_replay(self, replay: Replay) -> None:
        """Load a whole recording; the page plays it (Play / Pause and the slider)."""
        log = replay.log
        with self._lock:
            self._t = log.t.tolist()
            self._q = [tuple(row) for row in log.q.tolist()]
            self._q_ref = [tuple(row) for row in log.q_ref.tolist()]
            self._tau = [tuple(row) for row in log.tau.tolist()]
            self._states = [(t, f"{s.upper()} {b}".strip()) for t, s, b in replay.transitions]
            self._bricks_t = [t for t, _ in replay.brick_history]
            self._bricks_at = [
                (tuple(b for b, _ in shown), tuple(s for _, s in shown))
                for _, shown in replay.brick_history
            ]
            self.finished = True
            self._replay = True
        for goal in replay.goals:
            self.server.scene.add_line_segments(
                f"/goals/{goal.name}", _edges(goal), GOAL_RGB, thickness=0.002
            )
        self._follow.value = False  # type: ignore[misc]  # viser has a setter
        self._follow.visible = False
        self._slider.value = 0.0  # type: ignore[misc]
        self._play.visible = True
        self._cancel_button.visible = False

    def finish(self, t: float, bricks: Sequence[Brick]) -> None:
        """The bricks where the robot says they ended; Cancel no longer applies."""
        with self._lock:
            self._tracker.set_final(bricks)
            self._keep_bricks(t)
            self.finished = True
        self._cancel_button.disabled = True

    # -- drawing, on the render thread -------------------------------------------------------

    def _render_loop(self) -> None:
        period = 1.0 / RENDER_HZ
        last_index = -1
        plot_due = 0.0
        clock = 0.0
        while not self._stop.wait(period):
            clock += period
            try:
                last_index = self._render(last_index)
                if clock >= plot_due:
                    plot_due = clock + PLOT_PERIOD
                    self._plot()
            except Exception:  # a closed server while stopping; the next stop check ends it
                if self._stop.is_set():
                    return
                raise

    def _render(self, last_index: int) -> int:
        with self._lock:
            n = len(self._t)
            if n == 0:
                return last_index
            t_last = self._t[-1]
            if self._replay and self._play.value:  # play the recording at real time
                t_next = min(float(self._slider.value) + 1.0 / RENDER_HZ, t_last)
                self._slider.value = t_next  # type: ignore[misc]  # viser has a setter
                if t_next >= t_last:
                    self._play.value = False  # type: ignore[misc]  # at the end: pause
            if self._follow.value:
                self._slider.max = max(t_last, 0.02)
                self._slider.value = t_last  # type: ignore[misc]  # viser has a setter
                index = n - 1
            else:
                self._slider.max = max(t_last, 0.02)
                index = nearest_index(self._t, float(self._slider.value))
            t_show = self._t[index]
            q = self._q[index]
            k = max(0, bisect.bisect_right(self._bricks_t, t_show) - 1)
            bricks = self._bricks_at[k] if self._bricks_at else ((), ())
            s = bisect.bisect_right([st for st, _ in self._states], t_show) - 1
            label = self._states[s][1] if s >= 0 else "SELECT"
            new_q = self._q[len(self._ee) : n]
        # the trail's points: computed here, not on the tick, and outside the lock; only this
        # thread touches _ee
        self._ee.extend(self._arm.ee_position(np.array(row)) for row in new_q)
        trail = self._ee[: index + 1]
        if index != last_index:
            self._viz.display(pinocchio_q(self._model, q))
            self._draw_trail(trail)
        self._draw_bricks(bricks)
        where = "live" if self._follow.value else "replaying"
        if self._replay:
            where = "playing" if self._play.value else "paused"
        self._state_md.content = f"**state**: {label}  \nt = {t_show:.2f} s ({where})"
        return index

    def _draw_trail(self, points: list[np.ndarray]) -> None:
        if len(points) < 2:
            return
        step = max(1, len(points) // TRAIL_POINTS)
        p = np.array([*points[::step], points[-1]])
        segments = np.stack([p[:-1], p[1:]], axis=1)
        self.server.scene.add_line_segments("/trail", segments, TRAIL_RGB, thickness=0.003)

    def _draw_bricks(self, shown: tuple[tuple[Brick, ...], tuple[str, ...]]) -> None:
        if shown == self._shown_bricks:
            return
        self._shown_bricks = shown
        for brick, status in zip(*shown, strict=True):
            box = self._boxes.get(brick.name)
            rgb = STATUS_RGB.get(status, STATUS_RGB["pending"])
            if box is None:
                s = brick.size
                self._boxes[brick.name] = self.server.scene.add_box(
                    f"/bricks/{brick.name}",
                    color=rgb,
                    dimensions=(s, s, s),
                    position=np.array(brick.position),
                    wxyz=_wxyz(brick.yaw),
                )
            else:
                box.position = np.array(brick.position)
                box.wxyz = _wxyz(brick.yaw)
                box.color = rgb

    def _plot(self) -> None:
        with self._lock:
            n = len(self._t)
            step = max(1, n // PLOT_POINTS)
            t = np.array(self._t[::step])
            q = np.array(self._q[::step]).reshape(-1, 6)
            q_ref = np.array(self._q_ref[::step]).reshape(-1, 6)
            tau = np.array(self._tau[::step]).reshape(-1, 6)
        if len(t) < 2:
            return
        joints = (q[:, 0], q_ref[:, 0], q[:, 1], q_ref[:, 1], q[:, 2], q_ref[:, 2])
        self._joints_plot.data = (t, *joints)
        self._torque_plot.data = (t, tau[:, 0], tau[:, 1], tau[:, 2])

    def close(self) -> None:
        """Stop drawing and serving."""
        self._stop.set()
        self._render_thread.join(2.0)
        with contextlib.redirect_stdout(io.StringIO()):  # and a "Server stopped" line
            self.server.stop()


def _no_share_url(verbose: bool = True) -> None:
    """In place of viser's share-URL request: this view stays on the host it serves."""
    return None
