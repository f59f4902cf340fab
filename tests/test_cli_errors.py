"""Expected failures of the data commands are one line naming the input (exit status 2), with the traceback
behind ``--debug``; ``gspr info`` reads a wire file as ``gspr describe`` does; ``gspr export`` writes one."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gspr.cli import app

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
FRAME = SHARED / "nuscenes_mini_frame"


def run(*args: str):
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})


@pytest.fixture
def frame_copy(tmp_path) -> Path:
    if not FRAME.is_dir():
        pytest.skip(f"{FRAME} is not available")
    out = tmp_path / "frame"
    shutil.copytree(FRAME, out)
    return out


def _one_line_error(result, *expected: str) -> str:
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.output
    for text in expected:
        assert text in errors[0], errors[0]
    return errors[0]


def test_corrupt_jpeg_and_cut_json_are_one_line_naming_the_input(frame_copy):
    jpeg = frame_copy / "CAM_FRONT.jpg"
    jpeg.write_bytes(jpeg.read_bytes()[:5000])
    _one_line_error(run("info", str(frame_copy)), str(frame_copy), "CAM_FRONT", "could not be decoded")
    _one_line_error(run("describe", str(frame_copy), "--window-size", "1"), str(frame_copy), "CAM_FRONT")
    meta = frame_copy / "frame.json"
    meta.write_text(meta.read_text()[:3000])
    _one_line_error(run("info", str(frame_copy)), str(frame_copy), "Expecting")
    debug = run("--debug", "info", str(frame_copy))
    assert debug.exit_code != 0 and type(debug.exception).__name__ == "JSONDecodeError"


def test_a_window_without_cameras_and_a_truncated_scan(tmp_path):
    from tests.service.recordings import kitti_sequence

    kitti = kitti_sequence(tmp_path / "kitti")
    _one_line_error(run("describe", str(kitti)), str(kitti), "no cameras", "lidar-only")
    scan = kitti / "velodyne" / "000001.bin"
    data = scan.resolve().read_bytes()
    scan.unlink()
    scan.write_bytes(data[: len(data) // 2 + 6])  # cut mid-point
    _one_line_error(run("info", str(kitti), "--window-size", "3"), str(kitti))


def test_info_reads_a_wire_file_that_export_wrote(frame_copy, tmp_path):
    out = tmp_path / "w.msgpack"
    r = run("export", str(frame_copy), "--window-size", "1", "--query", "--out", str(out))
    assert r.exit_code == 0 and "relative poses" in r.output, r.output
    info = run("info", str(out))
    assert info.exit_code == 0 and "wire window" in info.output and "CAM_FRONT" in info.output, info.output
    assert "poses=relative" in info.output
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(out.read_bytes()[:1000])
    _one_line_error(run("info", str(bad)), str(bad))
