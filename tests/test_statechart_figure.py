"""The statechart figure, measured as drawn: every state and transition shown, nothing overlaps.

The figure is drawn on the Agg canvas and every Text artist's and state box's window extent
(in pixels) is read back. State names are the texts equal to a state's name; transition
labels are the other texts naming TaskChart events; anything else (the title) only has to
keep clear of the labels and stay inside the figure. Two extents "overlap" when they share
more than OVERLAP_TOLERANCE_PX of width and of height, so touching edges are allowed and a
shared strip of even one pixel is not.
"""

from __future__ import annotations

import itertools
import re

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
from matplotlib.transforms import Bbox

from pickplace.task.statechart import TaskChart, statechart_figure, transitions

OVERLAP_TOLERANCE_PX = 0.0  # [px] extents may touch but not share any area
EVENT_NAME = re.compile(r"[a-z_]+")  # a transition event, as the labels spell them


def overlap(a: Bbox, b: Bbox) -> bool:
    """Whether `a` and `b` share more than the tolerance in both directions."""
    dx = min(a.x1, b.x1) - max(a.x0, b.x0)
    dy = min(a.y1, b.y1) - max(a.y0, b.y0)
    return dx > OVERLAP_TOLERANCE_PX and dy > OVERLAP_TOLERANCE_PX


def contains(outer: Bbox, inner: Bbox) -> bool:
    """Whether `inner` lies in `outer`, up to the tolerance."""
    tol = OVERLAP_TOLERANCE_PX
    return (
        inner.x0 >= outer.x0 - tol
        and inner.y0 >= outer.y0 - tol
        and inner.x1 <= outer.x1 + tol
        and inner.y1 <= outer.y1 + tol
    )


class Drawn:
    """The figure's texts and state boxes, with their extents after a real draw."""

    def __init__(self, fig: Figure) -> None:
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        ax = fig.axes[0]
        self.frame = fig.bbox
        self.state_names = {s.name: s.id for s in TaskChart.states_map.values()}
        self.boxes = {
            p.get_gid(): p.get_window_extent(renderer)
            for p in ax.patches
            if isinstance(p, FancyBboxPatch)
        }
        self.arrows = [p.get_window_extent(renderer) for p in ax.patches if isinstance(p, FancyArrowPatch)]
        texts = [(t.get_text(), t.get_window_extent(renderer)) for t in fig.texts + ax.texts]
        self.names = [(s, e) for s, e in texts if s in self.state_names]
        self.labels = [(s, e) for s, e in texts if s not in self.state_names and set(events(s)) & all_events()]
        self.others = [(s, e) for s, e in texts if (s, e) not in self.names + self.labels]


def events(label: str) -> list[str]:
    """The event names in a label ("cancel,\\nno_bricks" -> ["cancel", "no_bricks"])."""
    return EVENT_NAME.findall(label)


def all_events() -> set[str]:
    return {e for _, _, names in transitions() for e in names.split(", ")}


def chart_transitions() -> list[tuple[str, str, str]]:
    """(source id, target id, event) for every event of every TaskChart transition."""
    rows = []
    for state in TaskChart.states_map.values():
        for transition in state.transitions:
            for event in transition.events:
                if "." not in str(event):  # "done.state.x" is an alias of "done_state_x"
                    rows.append((transition.source.id, transition.target.id, str(event)))
    return rows


def compounds_holding(state_id: str) -> set[str]:
    return {s.id for s in TaskChart.states_map[state_id].ancestors()}


@pytest.fixture(scope="module")
def drawn() -> Drawn:
    return Drawn(statechart_figure())


def test_the_figure_is_1000_by_600_px(drawn: Drawn) -> None:
    assert (drawn.frame.width, drawn.frame.height) == (1000, 600)


def test_each_state_has_one_box_and_one_name_inside_it(drawn: Drawn) -> None:
    assert set(drawn.boxes) == {f"state:{s}" for s in TaskChart.states_map}
    names = [s for s, _ in drawn.names]
    assert sorted(names) == sorted(drawn.state_names)  # each exactly once
    for name, extent in drawn.names:
        assert contains(drawn.boxes[f"state:{drawn.state_names[name]}"], extent), name


def test_state_names_keep_clear_of_each_other_and_of_other_boxes(drawn: Drawn) -> None:
    for (a, ea), (b, eb) in itertools.combinations(drawn.names, 2):
        assert not overlap(ea, eb), (a, b)
    for name, extent in drawn.names:
        own = drawn.state_names[name]
        for gid, box in drawn.boxes.items():
            state = gid.removeprefix("state:")
            # a name may lie in the compounds holding its state, never in another box
            if state != own and state not in compounds_holding(own):
                assert not overlap(extent, box), (name, state)


def test_each_transition_event_is_labelled_exactly_once(drawn: Drawn) -> None:
    labelled = [e for label, _ in drawn.labels for e in events(label)]
    expected = chart_transitions()
    assert len(labelled) == len(expected)
    # a label names events of one (source, target) pair: find it by the label's text
    by_pair = {}
    for source, target, names in transitions():
        by_pair[source, target] = sorted(names.split(", "))
    label_events = sorted(sorted(events(label)) for label, _ in drawn.labels)
    assert label_events == sorted(by_pair.values())
    assert {(s, t) for s, t, _ in expected} == set(by_pair)
    for source, target, event in expected:
        assert event in by_pair[source, target], (source, target, event)
    assert len(drawn.arrows) == len(by_pair)


def test_no_label_overlaps_another_label_a_name_or_other_text(drawn: Drawn) -> None:
    assert drawn.labels
    for (a, ea), (b, eb) in itertools.combinations(drawn.labels, 2):
        assert not overlap(ea, eb), (a, b)
    for label, extent in drawn.labels:
        for other, other_extent in drawn.names + drawn.others:
            assert not overlap(extent, other_extent), (label, other)


def test_no_label_overlaps_a_state_box(drawn: Drawn) -> None:
    # a compound's empty inside is free space: a label may lie wholly in it, but not
    # across its border
    for label, extent in drawn.labels:
        for gid, box in drawn.boxes.items():
            compound = bool(TaskChart.states_map[gid.removeprefix("state:")].states)
            if compound and contains(box, extent):
                continue
            assert not overlap(extent, box), (label, gid)


def test_everything_lies_inside_the_figure(drawn: Drawn) -> None:
    extents = [e for _, e in drawn.names + drawn.labels + drawn.others]
    extents += list(drawn.boxes.values()) + drawn.arrows
    for extent in extents:
        assert contains(drawn.frame, extent), extent
