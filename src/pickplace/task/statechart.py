"""The task's hierarchical statechart: SELECT -> PICKANDPLACE{PICK, PLACE} -> REST.

The chart only holds the states and the transitions between them; the `TaskRunner` decides
which event to send from each action outcome. python-statemachine checks the definition
when the class is created (every state reachable, no trap states), and the diagram is drawn
from this definition with matplotlib (no Graphviz needed).
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING

from statemachine import State, StateChart

if TYPE_CHECKING:
    from matplotlib.figure import Figure


class TaskChart(StateChart):
    """States and transitions of one pick-and-place task (the seed's Fig. 3, extended).

    PICKANDPLACE is the superstate whose failure transitions treat PICK and PLACE alike;
    SETDOWN puts a held brick back where it started before the task goes on or rests.
    """

    select = State("SELECT", initial=True)

    class pickandplace(State.Compound, name="PICKANDPLACE"):  # noqa: N801 (state id)
        pick = State("PICK", initial=True)
        place = State("PLACE")
        placed = State("PLACED", final=True)

        picked = pick.to(place)
        released = place.to(placed)

    setdown = State("SETDOWN")
    rest = State("REST")
    finished = State("DONE", final=True)

    next_brick = select.to(pickandplace)
    no_bricks = select.to(rest)
    done_state_pickandplace = pickandplace.to(select)
    give_up = pickandplace.to(select)
    give_up_holding = pickandplace.to(setdown)
    set_down = setdown.to(select)
    set_down_then_rest = setdown.to(rest)
    cancel = select.to(rest) | pickandplace.to(rest)
    cancel_holding = pickandplace.to(setdown)
    rested = rest.to(finished)


class TaskState(enum.Enum):
    """The task's states, by TaskChart state id (PICKANDPLACE is never the innermost one)."""

    SELECT = "select"
    PICKANDPLACE = "pickandplace"
    PICK = "pick"
    PLACE = "place"
    PLACED = "placed"
    SETDOWN = "setdown"
    REST = "rest"
    FINISHED = "finished"

    @property
    def label(self) -> str:
        """The name drawn in the statechart and printed in logs (e.g. "DONE")."""
        return str(TaskChart.states_map[self.value].name)


class Event(enum.Enum):
    """The events the runner sends (names of TaskChart's transitions)."""

    NEXT_BRICK = "next_brick"
    NO_BRICKS = "no_bricks"
    PICKED = "picked"
    RELEASED = "released"
    GIVE_UP = "give_up"
    GIVE_UP_HOLDING = "give_up_holding"
    SET_DOWN = "set_down"
    SET_DOWN_THEN_REST = "set_down_then_rest"
    CANCEL = "cancel"
    CANCEL_HOLDING = "cancel_holding"
    RESTED = "rested"


def leaf_state(chart: TaskChart) -> TaskState:
    """The innermost active state (e.g. PICK inside PICKANDPLACE)."""
    atomic = [s for s in chart.configuration if not s.states]
    return TaskState(atomic[-1].id)


# Where each state is drawn, in axes units: (x, y, width, height)
_LAYOUT = {
    "select": (0.05, 0.62, 0.16, 0.12),
    "pickandplace": (0.30, 0.40, 0.40, 0.50),
    "pick": (0.34, 0.68, 0.14, 0.12),
    "place": (0.52, 0.68, 0.14, 0.12),
    "placed": (0.43, 0.46, 0.14, 0.10),
    "setdown": (0.42, 0.08, 0.16, 0.12),
    "rest": (0.79, 0.62, 0.14, 0.12),
    "finished": (0.79, 0.22, 0.14, 0.12),
}


def transitions() -> list[tuple[str, str, str]]:
    """(source id, target id, events) of TaskChart's event transitions, one row per pair.

    Events between the same two states share a row ("cancel, no_bricks"); the compound
    state's initial entry (no event) is left out.
    """
    events: dict[tuple[str, str], set[str]] = {}
    for state in TaskChart.states_map.values():
        for transition in state.transitions:
            names = [str(e) for e in transition.events if "." not in str(e)]
            if names:
                key = (transition.source.id, transition.target.id)
                events.setdefault(key, set()).update(names[:1])
    return sorted((s, t, ", ".join(sorted(names))) for (s, t), names in events.items())


def statechart_figure() -> Figure:
    """The statechart drawn from TaskChart's definition (states, nesting, transitions)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    fig = Figure(figsize=(10.0, 6.0), dpi=100)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.axis("off")
    centres = {}
    for state in TaskChart.states_map.values():
        x, y, w, h = _LAYOUT[state.id]
        compound = bool(state.states)
        ax.add_patch(
            FancyBboxPatch(
                (x, y),
                w,
                h,
                boxstyle="round,pad=0.005,rounding_size=0.02",
                facecolor="none" if compound else ("0.92" if not state.final else "0.8"),
                edgecolor="0.2",
                linewidth=1.4 if compound else 1.0,
                linestyle="--" if compound else "-",
            )
        )
        label_y = y + h - 0.03 if compound else y + h / 2
        ax.text(
            x + w / 2,
            label_y,
            state.name,
            ha="center",
            va="center",
            fontsize=10,
            fontweight="bold" if compound else "normal",
        )
        centres[state.id] = (x + w / 2, y + h / 2)
    rows = transitions()
    pairs = {(s, t) for s, t, _ in rows}

    def anchor(state_id: str, towards: tuple[float, float]) -> tuple[float, float]:
        # the middle of the box side that faces `towards`
        x, y, w, h = _LAYOUT[state_id]
        cx, cy = x + w / 2, y + h / 2
        dx, dy = towards[0] - cx, towards[1] - cy
        if abs(dx) * h > abs(dy) * w:
            return (x + w if dx > 0 else x, cy)
        return (cx, y + h if dy > 0 else y)

    for source, target, events in rows:
        x0, y0 = anchor(source, centres[target])
        x1, y1 = anchor(target, centres[source])
        bend = 0.3 if (target, source) in pairs else 0.12
        arrow = FancyArrowPatch(
            (x0, y0),
            (x1, y1),
            connectionstyle=f"arc3,rad={bend}",
            arrowstyle="-|>",
            mutation_scale=12,
            color="tab:blue",
            shrinkA=2,
            shrinkB=2,
            linewidth=1.0,
        )
        ax.add_patch(arrow)
        ax.text(
            (x0 + x1) / 2 + bend * (y1 - y0) / 2,
            (y0 + y1) / 2 - bend * (x1 - x0) / 2,
            events,
            fontsize=7,
            color="tab:blue",
            ha="center",
            va="center",
            bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.5},
        )
    ax.text(0.01, 0.97, "pickplace task statechart (drawn from TaskChart)", fontsize=11, va="top")
    return fig
