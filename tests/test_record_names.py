"""Names a `--record` path can have: an empty one is refused as empty, one too long for its
folder as too long (exit 2, before the run, nothing written); an existing target whose
partial name (`<stem>.partial-XXXXXXXX<suffix>`) would be too long gets its stem cut.

Real files on the test's file system (ext4 or tmpfs: 255-byte names).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from recording_helpers import record_joint_states

from pickplace.cli.main import main
from pickplace.model.loader import load_arm
from pickplace.recording.mcap_file import PARTIAL, partial_name
from pickplace.recording.mcap_reading import Ending
from pickplace.recording.replay import load_recording

NAME_MAX = 255  # [bytes] the longest file name of the test's file system (ext4, tmpfs)


def test_an_empty_record_path_is_refused_as_empty(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exited:
        main(["demo", "--record", "", "--out", str(out)])
    assert exited.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--record" in line and "the path is empty" in line and "folder" not in line
    assert not out.exists()


def test_a_record_name_too_long_itself_is_refused_before_the_run(tmp_path: Path, capsys) -> None:
    name = "n" * (NAME_MAX + 1 - len(".mcap")) + ".mcap"  # one byte more than a name can have
    out = tmp_path / "out"
    code = main(["demo", "--no-figures", "--record", str(tmp_path / name), "--out", str(out)])
    assert code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"its name is {NAME_MAX + 1} bytes long, more than the {NAME_MAX}" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("stem", ["a" * 240, "é" * 120], ids=["ascii", "two-byte"])
def test_a_long_existing_record_target_gets_a_partial_name_that_fits(
    tmp_path: Path, stem: str
) -> None:
    """A 245-byte name fits; `<stem>.partial-XXXXXXXX.mcap` beside it would not (262
    bytes): its stem is cut (whole characters), the recording finishes and is renamed."""
    path = tmp_path / f"{stem}.mcap"
    assert len(os.fsencode(path.name)) == 245
    path.write_bytes(b"earlier")
    recording = record_joint_states(path, 60)
    partial = recording.writing
    assert partial is not None and partial.parent == tmp_path
    assert len(os.fsencode(partial.name)) <= NAME_MAX
    assert partial.name.startswith(stem[:100]) and partial.suffix == ".mcap"
    assert PARTIAL in partial.name
    recording.close()
    assert load_recording(path, load_arm()).ending is Ending.FINISHED
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_partial_names_keep_the_tag_and_cut_only_what_they_must() -> None:
    tag = "0123abcd"
    assert partial_name(Path("run.mcap"), tag, 255) == f"run{PARTIAL}{tag}.mcap"
    cut = partial_name(Path("x" * 250 + ".mcap"), tag, 255)
    assert cut == "x" * (255 - len(f"{PARTIAL}{tag}.mcap")) + f"{PARTIAL}{tag}.mcap"
    # a suffix too long for any stem: cut too, the tag stays whole
    odd = partial_name(Path("a." + "s" * 250), tag, 255)
    assert len(odd) == 255 and odd.startswith(f"{PARTIAL}{tag}.sss")
