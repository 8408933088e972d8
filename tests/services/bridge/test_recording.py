"""Recorder: .rrd written to .part and completed on close; entity_paths reads it back."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
import rerun as rr

from kobo.services.bridge.mapping import SIM_TIMELINE, WALL_TIMELINE, LogFrame, static_entries
from kobo.services.bridge.recording import Recorder, RecordingError, entity_paths, partial_path

NOW_S = 1_800_000_000.0


def test_recording_is_complete_only_after_close(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "run.rrd"
    recorder = Recorder("kobo-test", record_path=target)
    recorder.log_static(static_entries())
    recorder.apply(LogFrame(NOW_S, 0.5, (("robot/joint_state/q1", rr.Scalars(0.1)),)))
    recorder.apply(LogFrame(NOW_S, None, (("task/events", rr.TextLog("hello")),)))
    assert not target.exists() and partial_path(target).exists()
    assert recorder.close() == target
    assert target.is_file() and not partial_path(target).exists()
    assert entity_paths(target) == {"robot/joint_state/q1", "task/events"}
    # The footer/manifest is there: the lazy store opens without reading every chunk.
    schema = rr.chunk.RrdReader(target).store().schema()
    timelines = {column.name for column in schema.index_columns()}
    assert {WALL_TIMELINE, SIM_TIMELINE} <= timelines
    assert recorder.close() == target  # idempotent


def test_frames_after_close_are_dropped(tmp_path: Path) -> None:
    recorder = Recorder("kobo-test", record_path=tmp_path / "a.rrd")
    recorder.close()
    recorder.apply(LogFrame(NOW_S, None, (("late", rr.Scalars(1.0)),)))
    assert recorder.frames == 0


def test_entity_paths_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        entity_paths(tmp_path / "missing.rrd")
    garbage = tmp_path / "garbage.rrd"
    garbage.write_bytes(b"not an rrd at all")
    with pytest.raises(RecordingError, match=r"garbage\.rrd: not a readable"):
        entity_paths(garbage)


def test_a_recorder_needs_a_sink() -> None:
    with pytest.raises(ValueError, match="record path"):
        Recorder("kobo-test")


def test_a_recording_without_footer_is_still_read(tmp_path: Path) -> None:
    # What a killed bridge or `rerun --save` leaves: chunks, but no footer/manifest.
    legacy = tmp_path / "legacy.rrd"
    stream = rr.RecordingStream("kobo-test", recording_id="legacy")
    stream.set_sinks(rr.FileSink(str(legacy), write_footer=False))
    stream.log("mocap/alice/wrist", rr.Points3D([(0.0, 0.0, 1.0)]))
    stream.flush()
    stream.disconnect()
    # The fast path (manifest) indeed does not apply.
    with pytest.raises(RuntimeError, match="without footer"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rr.chunk.RrdReader(legacy).store()
    assert entity_paths(legacy) == {"mocap/alice/wrist"}
