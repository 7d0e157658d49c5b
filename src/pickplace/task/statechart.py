"""The task's hierarchical statechart: SELECT -> PICKANDPLACE{PICK, PLACE} -> REST.

The chart only holds the states and the transitions between them; the `TaskRunner` decides
which event to send from each action outcome. python-statemachine checks the definition
when the class is created (every state reachable, no trap states);
`pickplace.view.statechart_figure` draws the diagram from this definition.
"""

from __future__ import annotations

import enum

from statemachine import State, StateChart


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
