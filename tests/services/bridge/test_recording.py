"""Recorder: .rrd written to .part and completed on close; entity_paths reads it back."""

from __future__ import annotations

import math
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


def rows_per_entity(path: Path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_batched_rows_are_sent_as_one_chunk_per_entity_and_period(tmp_path: Path) -> None:
    target = tmp_path / "batched.rrd"
    # A period no test run reaches: everything goes out in the close's flush.
    recorder = Recorder("kobo-test", record_path=target, batch_period_s=5.0)
    for i in range(40):
        q = rr.Scalars([0.1 * i] * 7)
        recorder.apply(LogFrame(NOW_S + i * 0.02, i * 0.02, (("robot/joint_state", q),)))
        recorder.apply(LogFrame(NOW_S + i * 0.02, None, (("task/events", rr.TextLog(f"{i}")),)))
    recorder.close()
    assert recorder.chunks_sent == 2  # two entities, one period
    assert rows_per_entity(target) == {"/robot/joint_state": 40, "/task/events": 40}
    store = rr.chunk.RrdReader(target).store()
    assert {WALL_TIMELINE, SIM_TIMELINE} <= {c.name for c in store.schema().index_columns()}


def test_unusable_times_never_reach_rerun(tmp_path: Path) -> None:
    # NaN, inf, 1e12 s (year 33658) or a negative sim time made set_time raise (issue 11).
    for batch_period_s in (0.0, 5.0):
        target = tmp_path / f"times-{batch_period_s}.rrd"
        recorder = Recorder("kobo-test", record_path=target, batch_period_s=batch_period_s)
        for wall_s, sim_s in [
            (math.nan, math.inf),
            (math.inf, math.nan),
            (1e12, -1.0),
            (-1e300, 1e300),
            (NOW_S, 0.25),
        ]:
            recorder.apply(LogFrame(wall_s, sim_s, (("x", rr.Scalars(1.0)),)))
        recorder.close()
        assert rows_per_entity(target) == {"/x": 5}


def test_an_earlier_recording_is_never_overwritten(tmp_path: Path) -> None:
    target = tmp_path / "kobo.rrd"
    first = Recorder("kobo-test", record_path=target)
    first.apply(LogFrame(NOW_S, None, (("first", rr.TextLog("one")),)))
    first.close()
    # What a killed bridge leaves: a .part without footer.
    killed = Recorder("kobo-test", record_path=target)
    killed.apply(LogFrame(NOW_S, None, (("killed", rr.TextLog("two")),)))
    killed._stream.flush()
    assert partial_path(target).exists()  # (the killed one is never closed)
    second = Recorder("kobo-test", record_path=target)
    second.apply(LogFrame(NOW_S, None, (("second", rr.TextLog("three")),)))
    second.close()
    assert entity_paths(target) == {"second"}
    assert len(killed.set_aside) == 1 and len(second.set_aside) == 1
    (complete,), (unfinished,) = killed.set_aside, second.set_aside
    assert complete.name.startswith("kobo.") and entity_paths(complete) == {"first"}
    assert unfinished.name.endswith(".unfinished.rrd") and entity_paths(unfinished) == {"killed"}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [complete.name, unfinished.name, "kobo.rrd"]
    )
    killed._stream.disconnect()


def test_closing_compacts_the_recording_and_keeps_its_content(tmp_path: Path) -> None:
    from kobo.services.bridge.blueprint import kobo_blueprint

    target = tmp_path / "compact.rrd"
    recorder = Recorder(
        "kobo-test",
        record_path=target,
        batch_period_s=1e-9,
        blueprint=kobo_blueprint(),
        compact=True,
    )
    for i in range(200):
        recorder.apply(
            LogFrame(NOW_S + i * 0.01, i * 0.01, (("robot/joint_state", rr.Scalars(i)),))
        )
    streamed = recorder.chunks_sent
    recorder.close()
    assert recorder.compacted is not None
    chunks = [c for c in rr.chunk.RrdReader(target).stream().to_chunks() if not c.is_static]
    assert streamed >= 100 and len(chunks) < 10  # one chunk per row streamed, few on disk
    assert rows_per_entity(target) == {"/robot/joint_state": 200}
    assert not target.with_name(target.name + ".compacting").exists()
    assert len(rr.chunk.RrdReader(target).blueprints()) == 1  # the layout survives it


def test_a_compacted_recording_is_streamed_without_an_in_memory_chunk_index(
    tmp_path: Path,
) -> None:
    # Issue 11: the bridge grew ~18 MB/min. The file sink's footer indexes every chunk and
    # holds that index in memory until close (benchmarks/bridge_viewer_lag.py measured the
    # growth going away without it); with compaction the footer comes at close instead.
    target = tmp_path / "long.rrd"
    recorder = Recorder("kobo-test", record_path=target, batch_period_s=1e-9, compact=True)
    recorder.apply(LogFrame(NOW_S, None, (("x", rr.Scalars(1.0)),)))
    recorder._stream.flush()
    with pytest.raises(RuntimeError, match="without footer"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rr.chunk.RrdReader(partial_path(target)).store()
    recorder.close()
    assert rr.chunk.RrdReader(target).store() is not None  # the compaction's footer


def test_a_compaction_without_budget_leaves_the_whole_file_for_kobo_compact(
    tmp_path: Path,
) -> None:
    # A bridge stopped late in its grace: no time left to compact. The recording is complete
    # (every row readable), only uncompacted; `kobo compact` does it later, in place.
    from click.testing import CliRunner

    from kobo.services.bridge.cli import compact_command

    target = tmp_path / "late.rrd"
    recorder = Recorder("kobo-test", record_path=target, batch_period_s=1e-9, compact=True)
    for i in range(50):
        recorder.apply(
            LogFrame(NOW_S + i * 0.01, i * 0.01, (("robot/joint_state", rr.Scalars(i)),))
        )
    assert recorder.close(compact=False) == target
    assert recorder.compact_now(0.0) is None and recorder.compacted is None
    assert not target.with_name(target.name + ".compacting").exists()
    with warnings.catch_warnings():  # no footer yet: read chunk by chunk
        warnings.simplefilter("ignore", rr.error_utils.RerunWarning)
        assert rows_per_entity(target) == {"/robot/joint_state": 50}
        chunks = rr.chunk.RrdReader(target).stream().to_chunks()
        streamed = sum(1 for c in chunks if not c.is_static)
    result = CliRunner().invoke(compact_command, [str(target)])
    assert result.exit_code == 0, result.output
    assert "late.rrd" in result.output and "MiB" in result.output
    on_disk = sum(1 for c in rr.chunk.RrdReader(target).stream().to_chunks() if not c.is_static)
    assert streamed >= 25 and on_disk < 5
    assert rows_per_entity(target) == {"/robot/joint_state": 50}
    assert rr.chunk.RrdReader(target).store() is not None  # with footer now


def test_kobo_compact_of_a_missing_or_foreign_file_is_one_line(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from kobo.services.bridge.cli import compact_command

    missing = CliRunner().invoke(compact_command, [str(tmp_path / "nope.rrd")])
    assert missing.exit_code == 2 and "nope.rrd: no such recording" in missing.output
    garbage = tmp_path / "garbage.rrd"
    garbage.write_bytes(b"not an rrd")
    foreign = CliRunner().invoke(compact_command, [str(garbage)])
    assert foreign.exit_code == 1 and "garbage.rrd: not a readable" in foreign.output
    assert garbage.read_bytes() == b"not an rrd"
