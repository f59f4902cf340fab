"""nuScenes as the official devkit lays it out on disk, read without the devkit.

    ROOT/v1.0-{mini,trainval,test}/{scene,sample,sample_data,calibrated_sensor,sensor,ego_pose,
                                    sample_annotation,instance,category,attribute,log}.json
    ROOT/samples/<CHANNEL>/<file>   keyframes (LIDAR_TOP .pcd.bin: float32 x 5; CAM_* .jpg)
    ROOT/sweeps/<CHANNEL>/<file>    intermediate sweeps (not used: GSPR windows are keyframes)

One frame per keyframe sample. The frame's ego pose is the LIDAR_TOP sample_data's ego pose; each camera's
``cam_to_ego`` is motion-compensated into that pose (the camera fired at a slightly different time), so that
projecting a LiDAR point with it is exact. Annotations (global frame, size as w, l, h) become ego-frame Boxes;
``moving`` comes from the attribute (as in GSPR's preprocessing, an annotation with no attribute counts as moving).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Iterator

import numpy as np

from gspr.data.codec import decode_image
from gspr.data.loaders.nuscenes_frame import read_lidar_bin
from gspr.data.semantics import box_semantic_class
from gspr.data.window import Boxes, Camera, Frame, SensorWindow
from gspr.data.windowing import iter_windows

LIDAR_CHANNEL = "LIDAR_TOP"
CAMERA_CHANNELS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
MOVING_ATTRIBUTES = frozenset({"vehicle.moving", "pedestrian.moving", "cycle.with_rider"})
STILL_ATTRIBUTES = frozenset(
    {"vehicle.parked", "vehicle.stopped", "pedestrian.standing", "pedestrian.sitting_lying_down", "cycle.without_rider"}
)
TABLES = ("scene", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose", "sample_annotation",
          "instance", "category", "attribute", "log")


def quat_to_matrix(q: list[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def transform(rotation: list[float], translation: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(rotation)
    T[:3, 3] = translation
    return T


def is_moving(category: str, attribute_names: list[str]) -> bool:
    """Vehicles, humans and cycles move unless an attribute says they are still (as GSPR reads them, no
    attribute counts as moving); other categories (barriers, cones, debris) never move."""
    if box_semantic_class(category) is None:
        return False
    if any(a in MOVING_ATTRIBUTES for a in attribute_names):
        return True
    return not any(a in STILL_ATTRIBUTES for a in attribute_names)


@dataclass
class SceneInfo:
    token: str
    name: str
    location: str
    sample_tokens: list[str]


class NuScenesLoader:
    def __init__(self, root: Path | str, version: str | None = None):
        self.root = Path(root)
        if version is None:
            found = sorted(p.parent.name for p in self.root.glob("v1.0-*/sample.json"))
            if not found:
                raise FileNotFoundError(f"{self.root}: no v1.0-*/sample.json tables")
            version = found[0]
        self.version = version
        self._tables = {t: self._read(t) for t in TABLES}

    def _read(self, table: str) -> dict[str, dict]:
        path = self.root / self.version / f"{table}.json"
        if not path.is_file():
            raise FileNotFoundError(f"missing nuScenes table {path}")
        return {r["token"]: r for r in json.loads(path.read_text())}

    @cached_property
    def _keyframe_data(self) -> dict[str, dict[str, dict]]:
        """sample token -> channel -> keyframe sample_data record."""
        out: dict[str, dict[str, dict]] = {}
        for sd in self._tables["sample_data"].values():
            if not sd.get("is_key_frame", False):
                continue
            cs = self._tables["calibrated_sensor"][sd["calibrated_sensor_token"]]
            channel = self._tables["sensor"][cs["sensor_token"]]["channel"]
            out.setdefault(sd["sample_token"], {})[channel] = sd
        return out

    @cached_property
    def _annotations(self) -> dict[str, list[dict]]:
        out: dict[str, list[dict]] = {}
        for ann in self._tables["sample_annotation"].values():
            out.setdefault(ann["sample_token"], []).append(ann)
        for anns in out.values():
            anns.sort(key=lambda a: a["token"])
        return out

    def scenes(self) -> list[SceneInfo]:
        scenes = []
        for sc in sorted(self._tables["scene"].values(), key=lambda s: s["name"]):
            tokens, tok = [], sc["first_sample_token"]
            while tok:
                tokens.append(tok)
                tok = self._tables["sample"][tok]["next"]
            location = self._tables["log"].get(sc["log_token"], {}).get("location", "")
            scenes.append(SceneInfo(sc["token"], sc["name"], location, tokens))
        return scenes

    def _pose(self, sd: dict) -> np.ndarray:
        ep = self._tables["ego_pose"][sd["ego_pose_token"]]
        return transform(ep["rotation"], ep["translation"])

    def _calib(self, sd: dict) -> dict:
        return self._tables["calibrated_sensor"][sd["calibrated_sensor_token"]]

    def ego_pose(self, sample_token: str) -> np.ndarray:
        """The keyframe's ego -> world pose (the LIDAR_TOP sample_data's, as ``load_frame`` gives it) without
        reading its files: ingest plans every window of a scene from these."""
        data = self._keyframe_data.get(sample_token, {})
        if LIDAR_CHANNEL not in data:
            raise ValueError(f"sample {sample_token} has no {LIDAR_CHANNEL} keyframe")
        return self._pose(data[LIDAR_CHANNEL])

    def timestamp(self, sample_token: str) -> float:
        """The sample's time in seconds, as ``load_frame`` gives it."""
        return self._tables["sample"][sample_token]["timestamp"] / 1e6

    def load_frame(self, sample_token: str) -> Frame:
        data = self._keyframe_data.get(sample_token, {})
        if LIDAR_CHANNEL not in data:
            raise ValueError(f"sample {sample_token} has no {LIDAR_CHANNEL} keyframe")
        lidar_sd = data[LIDAR_CHANNEL]
        cs = self._calib(lidar_sd)
        ego_pose = self._pose(lidar_sd)
        lidar = read_lidar_bin(self.root / lidar_sd["filename"])
        world_to_ego = np.linalg.inv(ego_pose)
        cameras = []
        for ch in CAMERA_CHANNELS:
            sd = data.get(ch)
            if sd is None:
                continue
            ccs = self._calib(sd)
            cam_to_ego = world_to_ego @ self._pose(sd) @ transform(ccs["rotation"], ccs["translation"])
            raw = (self.root / sd["filename"]).read_bytes()
            image = decode_image(f"{sd['filename']}", raw, "jpeg")
            cameras.append(Camera(ch, image, np.array(ccs["camera_intrinsic"], dtype=np.float64), cam_to_ego,
                                  None, raw, "jpeg"))
        return Frame(
            timestamp=self._tables["sample"][sample_token]["timestamp"] / 1e6,
            lidar=lidar,
            lidar_to_ego=transform(cs["rotation"], cs["translation"]),
            ego_pose=ego_pose,
            cameras=cameras,
            boxes=self._boxes(sample_token, world_to_ego),
        )

    def _boxes(self, sample_token: str, world_to_ego: np.ndarray) -> Boxes:
        anns = self._annotations.get(sample_token, [])
        if not anns:
            return Boxes.empty()
        centers, sizes, yaws, labels, moving = [], [], [], [], []
        for a in anns:
            R = world_to_ego[:3, :3] @ quat_to_matrix(a["rotation"])
            centers.append(world_to_ego[:3, :3] @ np.asarray(a["translation"]) + world_to_ego[:3, 3])
            w, l, h = a["size"]
            sizes.append((l, w, h))
            yaws.append(np.arctan2(R[1, 0], R[0, 0]))
            inst = self._tables["instance"][a["instance_token"]]
            category = self._tables["category"][inst["category_token"]]["name"]
            labels.append(category)
            moving.append(is_moving(category, [self._tables["attribute"][t]["name"] for t in a["attribute_tokens"]]))
        return Boxes(np.array(centers), np.array(sizes), np.array(yaws), labels, np.array(moving, dtype=bool))

    def windows(self, size: int = 3) -> Iterator[SensorWindow]:
        for scene in self.scenes():
            tokens = scene.sample_tokens

            def describe(c: int, scene=scene, tokens=tokens) -> tuple[str, dict[str, str]]:
                return f"nuscenes/{tokens[c]}", {"scene": scene.name, "location": scene.location, "sample_token": tokens[c]}

            yield from iter_windows(lambda i, tokens=tokens: self.load_frame(tokens[i]), len(tokens), size, describe)
