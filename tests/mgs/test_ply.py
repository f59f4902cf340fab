"""Standard 3D-GS .ply: exact round trip, the canonical header, channel-major f_rest, lower-degree files."""

from __future__ import annotations

import numpy as np
import pytest

from gspr.mgs.ply import FIELDS, PlyFormatError, read_ply, write_ply
from gspr.mgs.scene import GaussianScene

INRIA_FIELDS = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    + [f"f_rest_{i}" for i in range(45)]
    + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
)


def random_scene(n: int, seed: int = 0) -> GaussianScene:
    rng = np.random.default_rng(seed)
    f = lambda *s: rng.normal(size=s).astype(np.float32)  # noqa: E731
    scene = GaussianScene(f(n, 3), f(n, 3), f(n, 4), f(n, 16, 3), f(n))
    scene.means[0, 0] = -0.0  # signed zero, a subnormal and extremes must survive bit for bit
    scene.sh[1, 3, 2] = np.float32(1e-42)
    scene.opacity_logits[2] = np.finfo(np.float32).max
    return scene


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def test_round_trip_is_bit_exact(tmp_path):
    scene = random_scene(257)
    path = tmp_path / "scene.ply"
    write_ply(path, scene)
    back = read_ply(path)
    for name in ("means", "log_scales", "quats", "sh", "opacity_logits"):
        assert np.array_equal(bits(getattr(back, name)), bits(getattr(scene, name))), name


def test_header_is_the_standard_field_list(tmp_path):
    n = 5
    path = tmp_path / "scene.ply"
    write_ply(path, random_scene(n))
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    lines = raw[:end].decode("ascii").splitlines()
    assert lines[:3] == ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    assert lines[3:-1] == [f"property float {name}" for name in INRIA_FIELDS]
    assert lines[-1] == "end_header"
    assert list(FIELDS) == INRIA_FIELDS
    assert len(raw) - end == n * len(INRIA_FIELDS) * 4


def test_layout_channel_major_rest_and_zero_normals(tmp_path):
    scene = random_scene(3)
    path = tmp_path / "scene.ply"
    write_ply(path, scene)
    raw = path.read_bytes()
    body = np.frombuffer(raw[raw.index(b"end_header\n") + 11 :], dtype="<f4").reshape(3, len(FIELDS))
    col = {name: i for i, name in enumerate(FIELDS)}
    assert np.all(body[:, col["nx"] : col["nz"] + 1] == 0)
    assert body[1, col["f_rest_0"]] == scene.sh[1, 1, 0]  # R, first higher-order coefficient
    assert body[1, col["f_rest_15"]] == scene.sh[1, 1, 1]  # G
    assert body[1, col["f_rest_44"]] == scene.sh[1, 15, 2]  # B, last
    assert body[2, col["rot_0"]] == scene.quats[2, 0]  # w first
    assert body[0, col["opacity"]] == scene.opacity_logits[0]


def test_reads_lower_degree_files_and_ignores_extra_properties(tmp_path):
    n = 4
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(9)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3", "extra"]
    values = np.arange(n * len(names), dtype="<f4").reshape(n, len(names))
    head = "ply\nformat binary_little_endian 1.0\ncomment made by a viewer\n"
    head += f"element vertex {n}\n" + "".join(f"property float {k}\n" for k in names) + "end_header\n"
    path = tmp_path / "deg1.ply"
    path.write_bytes(head.encode() + values.tobytes())
    scene = read_ply(path)
    col = {k: i for i, k in enumerate(names)}
    assert np.array_equal(scene.sh[:, 1:4, 0], values[:, col["f_rest_0"] : col["f_rest_2"] + 1])
    assert np.array_equal(scene.sh[:, 1:4, 2], values[:, col["f_rest_6"] : col["f_rest_8"] + 1])
    assert np.all(scene.sh[:, 4:] == 0)
    assert np.array_equal(scene.quats[:, 0], values[:, col["rot_0"]])


@pytest.mark.parametrize(
    "head,match",
    [
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n", "binary_little_endian"),
        ("PLY\n", "magic"),
        ("ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n", "missing"),
    ],
)
def test_rejects_other_plys(tmp_path, head, match):
    path = tmp_path / "bad.ply"
    path.write_bytes(head.encode() + b"\0" * 64)
    with pytest.raises(PlyFormatError, match=match):
        read_ply(path)


def test_truncated_file_is_reported(tmp_path):
    path = tmp_path / "short.ply"
    write_ply(path, random_scene(10))
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(PlyFormatError, match="announces 10"):
        read_ply(path)
