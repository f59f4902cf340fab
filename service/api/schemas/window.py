"""Documentation models of the sensor-window wire form (gspr.data.codec), for the OpenAPI spec.

The codec, not these models, decodes and validates bodies (it is faster on large arrays and names the exact
field); these models describe the JSON form. The msgpack form is the same tree with ``data`` as raw bytes.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

Dtype = Literal["float32", "float64", "uint8", "uint16", "int32", "int64", "bool"]


class NDArrayWire(BaseModel):
    """An n-d array: little-endian bytes of ``dtype`` in C order, base64 in JSON, binary in msgpack."""

    dtype: Dtype
    shape: list[int] = Field(description="dimensions; the byte count must be prod(shape) * itemsize")
    data: str = Field(description="base64 (JSON) or bin (msgpack)")


class EncodedImageWire(BaseModel):
    encoding: Literal["jpeg", "png"]
    data: str = Field(description="the compressed image, base64 (JSON) or bin (msgpack)")


class CameraWire(BaseModel):
    name: str
    image: EncodedImageWire | NDArrayWire = Field(description="compressed image, or a uint8 (H, W, 3) RGB array")
    K: NDArrayWire = Field(description="(3, 3) OpenCV pinhole intrinsics for this image's resolution")
    cam_to_ego: NDArrayWire = Field(description="(4, 4) rigid camera -> ego transform")
    labels: NDArrayWire | None = Field(None, description="optional (H, W) per-pixel semantic label ids")


class BoxesWire(BaseModel):
    frame: Literal["ego", "lidar"] = "ego"
    center: NDArrayWire = Field(description="(M, 3) geometric centres")
    size: NDArrayWire = Field(description="(M, 3) length, width, height")
    yaw: NDArrayWire = Field(description="(M,) heading about +z, radians")
    label: list[str]
    moving: NDArrayWire = Field(description="(M,) bool")


class FrameWire(BaseModel):
    timestamp: float = Field(description="seconds")
    lidar: NDArrayWire = Field(description="(N, 4+) float32 x, y, z, intensity, ... in the LiDAR frame")
    lidar_to_ego: NDArrayWire = Field(description="(4, 4) rigid")
    ego_pose: NDArrayWire = Field(
        description="(4, 4) ego -> world for traversal ingest (pose_kind global); ego -> current ego for queries"
    )
    cameras: list[CameraWire] = Field(default_factory=list)
    boxes: BoxesWire | None = None


class WindowWire(BaseModel):
    """A sensor window: 3 consecutive frames by default (1 allowed) around frame ``current``."""

    version: Literal[1] = 1
    window_id: str | None = None
    current: int | None = Field(None, description="index of the current frame; default the middle one")
    pose_kind: Literal["global", "relative"] = "global"
    meta: dict[str, str] = Field(default_factory=dict)
    frames: list[FrameWire]


MSGPACK_TYPES = ("application/msgpack", "application/x-msgpack", "application/vnd.msgpack")


def window_request_body(array: bool = False, description: str = "") -> dict:
    """``openapi_extra`` documenting a raw window body (or an array of windows) in both encodings."""
    ref = {"$ref": "#/components/schemas/WindowWire"}
    json_schema = {"type": "array", "items": ref} if array else ref
    what = "an array of sensor windows" if array else "a sensor window"
    return {
        "requestBody": {
            "required": True,
            "description": description or what,
            "content": {
                "application/msgpack": {
                    "schema": {
                        "type": "string",
                        "format": "binary",
                        "description": f"{what} as msgpack: the WindowWire tree with array data as bin",
                    }
                },
                "application/json": {"schema": json_schema},
            },
        }
    }
