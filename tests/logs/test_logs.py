"""The log reader: typed episodes back, truncated files, foreign files, and a tool we did not write."""

import dataclasses
import shutil
import subprocess
import warnings

import numpy as np
import pytest
from mcap.writer import Writer

from hybridgrasp.collect.rollout import RolloutSpec, run_episodes
from hybridgrasp.errors import UserError
from hybridgrasp.logs import LogWriter, TruncatedLogWarning, read_episodes
from hybridgrasp.sim import SceneConfig, SimConfig

SMALL = SimConfig(scene=SceneConfig(image_size=48))


@pytest.fixture(scope="module")
def chunked_log(tmp_path_factory):
    """A heuristic log with one chunk per episode, and the file size once each episode was on disk."""
    path = tmp_path_factory.mktemp("logs") / "h.mcap"
    spec = RolloutSpec("heuristic", "builtin", SMALL, seed=9)
    records = list(run_episodes(spec, list(range(8))))
    ends = []
    writer = LogWriter(path, SMALL, {"config": "{}"}, flush_seconds=0.0)
    for record in records:
        writer.write(record)
        ends.append(writer._file.tell())
    writer.close()
    return path, records, ends


def test_read_back_matches_what_was_recorded(chunked_log):
    path, records, _ = chunked_log
    episodes = list(read_episodes(path))
    assert len(episodes) == len(records)
    for logged, record in zip(episodes, records, strict=True):
        assert logged.seed == record.seed and logged.objects == record.objects
        assert (logged.planner, logged.object_set, logged.env) == (record.planner, record.object_set, record.env)
        for a, b in zip(logged.steps, record.steps, strict=True):
            assert a.grasp == b.grasp and a.success == b.success and a.failure == b.failure
            assert np.array_equal(a.depth, b.depth)
            assert np.array_equal(a.position_probability, b.position_probability)
            assert np.array_equal(a.angle, b.angle)
            assert a.world == b.world and a.objects == b.objects and a.sim_time == b.sim_time


def test_truncated_at_random_offsets_reads_every_episode_completed_before(chunked_log, tmp_path):
    path, _, ends = chunked_log
    data = path.read_bytes()
    rng = np.random.default_rng(0)
    offsets = sorted(set(rng.integers(8, ends[-1], size=24).tolist()) | {ends[2], ends[2] - 1})
    assert len(offsets) >= 20
    for offset in offsets:
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:offset])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = [e.episode for e in read_episodes(cut)]
        # Every episode on disk in full by ``offset`` comes back; one whose chunk was cut short cannot.
        on_disk = sum(end <= offset for end in ends)
        started = sum(start < offset for start in [0, *ends[:-1]])
        assert got == list(range(len(got))), f"offset {offset}"
        assert on_disk <= len(got) <= started, f"offset {offset}"
        assert any(issubclass(w.category, TruncatedLogWarning) for w in caught)


def test_not_an_mcap_file_is_one_line_error(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_text("hello")
    with pytest.raises(UserError, match="not an MCAP file"):
        list(read_episodes(bad))
    with pytest.raises(UserError, match="does not exist"):
        list(read_episodes(tmp_path / "missing.mcap"))


def test_mcap_without_our_schemas_is_one_line_error(tmp_path):
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("Foo", "jsonschema", b"{}")
        channel = w.register_channel("/foo", "json", schema)
        w.add_message(channel, log_time=0, data=b"{}", publish_time=0)
        w.finish()
    with pytest.raises(UserError, match="not a hybridgrasp log"):
        list(read_episodes(other))


@pytest.mark.skipif(shutil.which("rerun") is None, reason="the rerun CLI ships with rerun-sdk (test extra)")
def test_rerun_imports_our_log_and_shows_depth_as_an_image(chunked_log, tmp_path):
    from rerun.chunk import RrdReader

    path, records, _ = chunked_log
    rrd = tmp_path / "h.rrd"
    subprocess.run(["rerun", "mcap", "convert", str(path), "-o", str(rrd)], check=True, capture_output=True,
                   timeout=120)
    images = 0
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/camera/depth" and "Image:buffer" in batch.schema.names:
            images += sum(v is not None for v in batch.column("Image:buffer").to_pylist())
    assert images == sum(len(r.steps) for r in records)


def test_logs_info_counts_episodes_successes_and_jaw_angles(chunked_log):
    from hybridgrasp.logs.info import LogsInfoConfig, format_info, logs_info

    path, records, _ = chunked_log
    result = logs_info(LogsInfoConfig(paths=(path,)))
    steps = [s for r in records for s in r.steps]
    assert result["episodes"] == len(records) and result["trials"] == len(steps)
    assert result["success_rate"] == pytest.approx(sum(s.success for s in steps) / len(steps))
    bins = [int((np.degrees(s.grasp.angle) + 90) // 15) for s in steps]  # 12 bins of 15 degrees from -90
    assert result["angle_histogram"] == [bins.count(b) for b in range(12)]
    assert "jaw angles" in format_info(result)


def test_a_log_records_the_library_releases_it_was_written_with(chunked_log):
    """The same seed on another numpy, pybullet or OpenCV release may give other bits: each log says which it had."""
    from importlib import metadata

    from hybridgrasp.logs.info import LogsInfoConfig, format_info, logs_info

    result = logs_info(LogsInfoConfig(paths=(chunked_log[0],)))
    libraries = result["files"][0]["libraries"]
    assert libraries["numpy"] == np.__version__ and libraries["pybullet"] == metadata.version("pybullet")
    assert libraries["torch"] == metadata.version("torch") and "python" in libraries
    assert f"written with python {libraries['python']}, numpy {np.__version__}" in format_info(result)


def test_digests_tell_equal_logs_from_different_ones(chunked_log, tmp_path):
    """`logs digest`: a log written again from the same episodes digests the same (whatever its metadata);
    one episode different changes that episode's topics; a truncated log is refused in one line."""
    from hybridgrasp.logs.digest import topic_digests

    path, records, ends = chunked_log
    again = tmp_path / "again.mcap"
    with LogWriter(again, SMALL, {"config": '{"other": 1}'}, flush_seconds=0.0) as writer:
        for record in records:
            writer.write(record)
    assert topic_digests(again) == topic_digests(path)
    other = tmp_path / "other.mcap"
    with LogWriter(other, SMALL, {"config": "{}"}) as writer:
        for record in records[:-1]:
            writer.write(record)
        writer.write(dataclasses.replace(records[-1], seed=records[-1].seed + 1))
    a, b = topic_digests(path), topic_digests(other)
    assert a["/episode"] != b["/episode"] and a["/camera/depth"] == b["/camera/depth"]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: ends[3]])
    with pytest.raises(UserError, match="to the end"):
        topic_digests(cut)
