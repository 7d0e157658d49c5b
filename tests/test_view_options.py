"""The live view's options: bad values are one line and exit 2, before anything runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from pickplace.cli.main import main


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--view-port", "0"], "argument --view-port: must be 1 to 65535, got 0"),
        (["--view-port", "99999999999999999999999"], "must be 1 to 65535, got 9999"),
        (["--view-port", "http"], "argument --view-port: not an integer: 'http'"),
        (["--view-for", "-1"], "--view-for"),
        # TEST-NET-1: an address no machine has, so binding fails at once (nothing is sent)
        (["--view-host", "192.0.2.1"], "--view-host 192.0.2.1: cannot listen there"),
    ],
)
def test_bad_view_options(tmp_path: Path, capsys, args: list[str], says: str) -> None:
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as parsed:
        code = main(["demo", "--view", "--no-figures", "--out", str(out), *args])
        raise SystemExit(code)
    assert parsed.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (out / "report.json").exists()


def test_the_slider_at_a_shown_time_finds_that_tick() -> None:
    """Every tick's time as the page shows it (0.01 s), typed into the slider, is that tick
    again, though the ticks' times carry rounding (50 Hz ticks summed in floats)."""
    from pickplace.view.live import nearest_index

    times, t = [], 0.0
    for _ in range(3000):
        times.append(t)
        t += 0.02
    assert any(float(f"{x:.2f}") < x for x in times)  # some lie just above their label
    for i, x in enumerate(times):
        assert nearest_index(times, float(f"{x:.2f}")) == i
    assert nearest_index(times, -1.0) == 0
    assert nearest_index(times, 1e9) == len(times) - 1
