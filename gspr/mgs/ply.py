"""The standard 3D-GS ``.ply`` (Inria ``save_ply``): what splat viewers load and what GSPR's voxeliser reads.

One binary little-endian vertex element, float32 properties in this order: x y z, nx ny nz (zeros), f_dc_0..2,
f_rest_0..44 (channel-major: the 15 higher-order coefficients of R, then G, then B), opacity (logit),
scale_0..2 (log), rot_0..3 (w x y z, unnormalised). Values are stored raw, as GaussianScene holds them, so a
write/read round trip is bit-exact.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gspr.mgs.scene import SH_COEFFS, GaussianScene

REST_COEFFS = SH_COEFFS - 1
FIELDS: tuple[str, ...] = (
    ("x", "y", "z", "nx", "ny", "nz")
    + tuple(f"f_dc_{i}" for i in range(3))
    + tuple(f"f_rest_{i}" for i in range(3 * REST_COEFFS))
    + ("opacity",)
    + tuple(f"scale_{i}" for i in range(3))
    + tuple(f"rot_{i}" for i in range(4))
)
_PLY_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}


class PlyFormatError(ValueError):
    """The file is not a 3D-GS binary little-endian ply."""


def header(n: int) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    lines += [f"property float {name}" for name in FIELDS]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def write_ply(path: str | Path, scene: GaussianScene) -> None:
    n = len(scene)
    record = np.zeros((n, len(FIELDS)), dtype="<f4")
    record[:, 0:3] = scene.means
    record[:, 6:9] = scene.sh[:, 0, :]
    record[:, 9 : 9 + 3 * REST_COEFFS] = np.transpose(scene.sh[:, 1:, :], (0, 2, 1)).reshape(n, -1)
    o = 9 + 3 * REST_COEFFS
    record[:, o] = scene.opacity_logits
    record[:, o + 1 : o + 4] = scene.log_scales
    record[:, o + 4 : o + 8] = scene.quats
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header(n))
        f.write(record.tobytes())


def _parse_header(f) -> tuple[int, list[tuple[str, str]]]:
    if f.readline().strip() != b"ply":
        raise PlyFormatError("not a ply file (missing 'ply' magic)")
    n, props, in_vertex = None, [], False
    while True:
        line = f.readline()
        if not line:
            raise PlyFormatError("header has no end_header")
        words = line.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format":
            if words[1:2] != ["binary_little_endian"]:
                raise PlyFormatError(f"only binary_little_endian ply is supported, got {' '.join(words[1:])}")
        elif words[0] == "element":
            if n is not None:
                raise PlyFormatError(f"only a single vertex element is supported, got another: {words[1]}")
            if words[1] != "vertex":
                raise PlyFormatError(f"expected element 'vertex', got {words[1]!r}")
            n, in_vertex = int(words[2]), True
        elif words[0] == "property" and in_vertex:
            if words[1] == "list" or words[1] not in _PLY_TYPES:
                raise PlyFormatError(f"property {words[-1]!r} has unsupported type {words[1]!r}")
            props.append((words[2], _PLY_TYPES[words[1]]))
    if n is None:
        raise PlyFormatError("no vertex element")
    return n, props


def read_ply(path: str | Path) -> GaussianScene:
    """Read a 3D-GS ply; SH bands absent from the file (lower-degree exports) are zero, extra properties ignored."""
    with open(path, "rb") as f:
        n, props = _parse_header(f)
        dtype = np.dtype([(name, t) for name, t in props])
        data = np.fromfile(f, dtype=dtype, count=n)
    if len(data) != n:
        raise PlyFormatError(f"{path}: header announces {n} vertices, file holds {len(data)}")
    names = set(dtype.names)
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    required += [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    missing = [name for name in required if name not in names]
    if missing:
        raise PlyFormatError(f"{path}: missing properties {missing}")
    n_rest = sum(1 for name in names if name.startswith("f_rest_"))
    if n_rest % 3 or n_rest > 3 * REST_COEFFS or any(f"f_rest_{i}" not in names for i in range(n_rest)):
        raise PlyFormatError(f"{path}: f_rest_* must be f_rest_0..f_rest_{{3k-1}} with k <= {REST_COEFFS}")

    def cols(keys: list[str]) -> np.ndarray:
        return np.stack([data[k].astype(np.float32) for k in keys], axis=1) if keys else np.zeros((n, 0), np.float32)

    sh = np.zeros((n, SH_COEFFS, 3), dtype=np.float32)
    sh[:, 0, :] = cols(["f_dc_0", "f_dc_1", "f_dc_2"])
    per_channel = n_rest // 3
    if per_channel:
        rest = cols([f"f_rest_{i}" for i in range(n_rest)]).reshape(n, 3, per_channel)
        sh[:, 1 : 1 + per_channel, :] = np.transpose(rest, (0, 2, 1))
    return GaussianScene(
        means=cols(["x", "y", "z"]),
        log_scales=cols([f"scale_{i}" for i in range(3)]),
        quats=cols([f"rot_{i}" for i in range(4)]),
        sh=sh,
        opacity_logits=data["opacity"].astype(np.float32),
    )
