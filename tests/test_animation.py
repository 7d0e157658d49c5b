"""out/task.gif: the animation's frames come from the run, and the GIF shows them moving."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pickplace.model.loader import load_arm
from pickplace.run.demo import run_demo
from pickplace.run.options import OutputOptions, TaskOptions
from pickplace.task.pattern import load_pattern
from pickplace.view.animation import FRAME_PERIOD, MAX_FRAMES, AnimationFrames


@pytest.fixture(scope="module")
def demo_with_figures(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("anim")
    frames = AnimationFrames(load_arm())
    report = run_demo(
        load_pattern("row"), task=TaskOptions(observers=[frames]), outputs=OutputOptions(out=out)
    )
    return out, frames, report


@pytest.mark.slow  # the run with figures behind demo_with_figures takes over 10 s
def test_frames_follow_the_run(demo_with_figures) -> None:
    _, frames, report = demo_with_figures
    log = report.log
    kept = frames.frames
    assert len(kept) >= report.task_time_s / FRAME_PERIOD  # one every FRAME_PERIOD, and the end
    by_time = {t: q for t, q in zip(log.t.tolist(), log.q, strict=True)}
    for frame in kept[:-1]:
        np.testing.assert_array_equal(frame.q, by_time[frame.t])
    gaps = np.diff([f.t for f in kept[:-1]])
    assert np.all(gaps >= FRAME_PERIOD - 1e-9) and np.all(gaps < FRAME_PERIOD + 0.05)
    final = {b.name: b for b in report.final_bricks}
    assert {b.name: b for b in kept[-1].bricks} == final
    assert set(kept[-1].statuses) == {"placed"}
    assert any("held" in f.statuses for f in kept)


@pytest.mark.slow
def test_gif_is_written_and_moves(demo_with_figures) -> None:
    out, _, _ = demo_with_figures
    gif = Image.open(out / "task.gif")
    assert gif.format == "GIF"
    assert gif.size == (360, 300)
    assert 10 <= gif.n_frames <= MAX_FRAMES + 1
    pictures = []
    for k in (0, gif.n_frames // 2, gif.n_frames - 1):
        gif.seek(k)
        pictures.append(np.asarray(gif.convert("RGB"), dtype=np.int16))
    changed = [np.mean(np.any(a != b, axis=2)) for a, b in itertools.pairwise(pictures)]
    assert min(changed) > 0.005  # more than 0.5 % of the pixels differ between those frames
    assert (out / "report.json").is_file()


def test_no_figures_no_gif(tmp_path: Path) -> None:
    run_demo(load_pattern("tower"), outputs=OutputOptions(out=tmp_path, figures=False))
    assert not (tmp_path / "task.gif").exists()
