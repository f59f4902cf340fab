"""The image-only baseline: panorama thumbnails of the camera ring, locally normalised, column-shift distance."""

import numpy as np
import pytest

from gspr.data.window import Camera
from gspr.eval.baselines.panorama import (
    PanoramaConfig,
    PanoramaIndex,
    local_normalise,
    make_descriptor,
    panorama_distance,
    render_panorama,
)

# nuScenes-like ring: (yaw of the optical axis in degrees, focal length in px at 160 x 90)
RING = [(0.3, 126.6), (-56.4, 126.1), (55.2, 127.3), (179.9, 80.9), (108.6, 125.7), (-110.8, 126.0)]


def rot_z(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def world_texture(az: np.ndarray, el: np.ndarray, place: int = 0) -> np.ndarray:
    """Grey level of a world seen from the origin, by azimuth and elevation (radians): stripes and blobs that
    vary smoothly enough to be sampled at 2 degrees; ``place`` 1 is another world."""
    if place == 1:
        return (110 + 50 * np.cos(2 * az + 1) * np.sin(6 * el) + 45 * np.sin(9 * az - 3 * el) + 25 * np.cos(5 * az)).clip(0, 255)
    return (120 + 60 * np.sin(3 * az) * np.cos(4 * el) + 40 * np.cos(7 * az + 5 * el) + 20 * np.sin(11 * az)).clip(0, 255)


def ring_cameras(vehicle_yaw_deg: float = 0.0, gain: float = 1.0, offset: float = 0.0, place: int = 0,
                 width: int = 160, height: int = 90) -> list[Camera]:
    """The ring photographing ``world_texture`` from a vehicle turned by ``vehicle_yaw_deg``."""
    # columns: the OpenCV camera axes (x right, y down, z forward) in an ego frame with x forward, y left, z up
    axes = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)
    cams = []
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    for i, (yaw, f) in enumerate(RING):
        K = np.array([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1]])
        R = rot_z(yaw) @ axes
        rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)], axis=-1)
        world = rays @ (rot_z(vehicle_yaw_deg) @ R).T
        az = np.arctan2(world[..., 1], world[..., 0])
        el = np.arctan2(world[..., 2], np.hypot(world[..., 0], world[..., 1]))
        grey = world_texture(az, el, place) * gain + offset
        cam_to_ego = np.eye(4)
        cam_to_ego[:3, :3] = R
        cams.append(Camera(f"CAM_{i}", np.repeat(grey.clip(0, 255).astype(np.uint8)[..., None], 3, axis=2), K,
                           cam_to_ego))
    return cams


def test_config_is_checked_by_field():
    assert PanoramaConfig().shape == (16, 180)
    with pytest.raises(ValueError, match="deg_per_px"):
        PanoramaConfig(deg_per_px=7.0)
    with pytest.raises(ValueError, match="elevation_deg"):
        PanoramaConfig(elevation_deg=(10.0, -10.0))
    for bad in (4, 1, 17):
        with pytest.raises(ValueError, match="window_px: expected an odd size from 3 to 16"):
            PanoramaConfig(window_px=bad)


def test_panorama_shows_the_world_in_every_direction():
    config = PanoramaConfig()
    pano, covered = render_panorama(ring_cameras(), config)
    assert pano.shape == config.shape and covered.all()  # the nuScenes ring sees all round at +-16 degrees
    rows, cols = config.shape
    el = np.radians(16.0 - (np.arange(rows) + 0.5) * 2.0)[:, None]
    az = np.radians((np.arange(cols) + 0.5) * 2.0)[None, :]
    expected = world_texture(np.arctan2(np.sin(az), np.cos(az)), el)
    # cell means of a smooth texture: within a few grey levels (JPEG-free, bilinear, area-averaged)
    assert np.median(np.abs(pano - expected)) < 3.0 and np.percentile(np.abs(pano - expected), 95) < 12.0


def test_a_frame_without_cameras_or_with_a_bad_image_is_refused():
    with pytest.raises(ValueError, match="cameras"):
        render_panorama([])
    cam = ring_cameras()[0]
    cam.image = cam.image[..., 0]
    with pytest.raises(ValueError, match=r"cameras\[CAM_0\].image"):
        render_panorama([cam])


@pytest.mark.parametrize("turn_cells", [0, 13, 90, 151])
def test_a_turn_of_the_vehicle_is_found_as_a_column_shift(turn_cells):
    base = make_descriptor(ring_cameras(0.0))
    turned = make_descriptor(ring_cameras(2.0 * turn_cells))
    other = make_descriptor(ring_cameras(0.0, place=1))
    dist, shift = panorama_distance(turned, np.stack([base, other]))
    # turning left by k cells moves what the vehicle sees k columns to lower azimuth
    assert shift[0] == (-turn_cells) % 180
    assert dist[0] < 0.1 and dist[1] > 0.5


def test_local_normalisation_removes_brightness_gain_and_offset():
    bright = make_descriptor(ring_cameras(gain=1.0))
    dim = make_descriptor(ring_cameras(gain=0.4, offset=30.0))  # a darker, hazier exposure of the same place
    assert panorama_distance(dim, bright)[0][0] < 0.05
    # by hand: a 3 x 3 window on a 3 x 4 panorama (wrapping round in azimuth, cut at the top and bottom)
    pano = np.array([[0, 0, 0, 0], [0, 9, 0, 0], [0, 0, 0, 0]], dtype=np.float32)
    out = local_normalise(pano, np.ones(pano.shape, bool), 3)
    # the centre cell's window is all 9 cells of columns 0-2: mean 1, spread sqrt(81/9 - 1) = sqrt(8)
    assert out[1, 1] == pytest.approx(8 / np.sqrt(8), rel=1e-5)
    # cell (0, 3): rows 0-1 of columns 2, 3 and 0 (wrapped), no 9 among them: flat, so 0
    assert out[0, 3] == 0.0
    # cell (0, 0): rows 0-1 of columns 3, 0, 1: six cells, one 9: mean 1.5, spread sqrt(81/6 - 2.25)
    assert out[0, 0] == pytest.approx(-1.5 / np.sqrt(81 / 6 - 2.25), rel=1e-5)
    covered = np.ones(pano.shape, bool)
    covered[1, 1] = False  # the 9 was never seen: nothing left to normalise
    assert np.all(local_normalise(pano, covered, 3) == 0)
    # a turn by any number of cells is a column shift of the normalised panorama
    rng = np.random.default_rng(1)
    big = rng.uniform(0, 255, (16, 180)).astype(np.float32)
    ones = np.ones(big.shape, bool)
    assert np.allclose(local_normalise(np.roll(big, 37, axis=1), ones, 5), np.roll(local_normalise(big, ones, 5), 37, axis=1),
                       atol=1e-4)


def test_fft_distance_equals_the_brute_force_over_all_shifts():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(4, 12))
    cands = rng.normal(size=(5, 4, 12))
    dist, shift = panorama_distance(q, cands)
    for m in range(5):
        sims = [np.sum(q * np.roll(cands[m], s, axis=1)) / (np.linalg.norm(q) * np.linalg.norm(cands[m]))
                for s in range(12)]
        assert shift[m] == int(np.argmax(sims)) and dist[m] == pytest.approx(1 - max(sims), abs=1e-5)
    assert panorama_distance(np.zeros((4, 12)), cands)[0] == pytest.approx(np.ones(5))
    with pytest.raises(ValueError, match="candidates"):
        panorama_distance(q, np.zeros((2, 4, 11)))


def test_index_finds_the_turned_place_among_others():
    rng = np.random.default_rng(0)
    config = PanoramaConfig()
    place = make_descriptor(ring_cameras(0.0), config)
    decoys = [local_normalise(rng.uniform(0, 255, config.shape).astype(np.float32), np.ones(config.shape, bool), 5)
              for _ in range(5)] + [make_descriptor(ring_cameras(0.0, place=1), config)]
    index = PanoramaIndex(config)
    index.add(np.stack(decoys[:3]))
    index.add(place)
    index.add(np.stack(decoys[3:]))
    idx, dist = index.search_many(make_descriptor(ring_cameras(180.0), config), k=10)  # the way back
    assert idx[0, 0] == 3 and dist[0, 0] < 0.1
    assert sorted(idx[0, :7]) == list(range(7)) and np.all(idx[0, 7:] == -1) and np.all(np.isinf(dist[0, 7:]))
    assert np.all(np.diff(dist[0, :7]) >= 0)
    with pytest.raises(ValueError, match="queries: expected shape"):
        index.search_many(np.zeros((3, 16, 90)))
    with pytest.raises(ValueError, match="k: expected a positive integer"):
        index.search_many(place, k=0)
    assert PanoramaIndex(config).search_many(place, k=2)[0].tolist() == [[-1, -1]]


def test_real_nuscenes_rig_covers_the_panorama(nuscenes_window):
    frame = nuscenes_window.current_frame
    _, covered = render_panorama(frame.cameras)
    assert len(frame.cameras) == 6 and covered.all()
    desc = make_descriptor(frame.cameras)
    assert np.isfinite(desc).all() and np.count_nonzero(desc) > 0.9 * desc.size
    # the same frame, looked up among itself turned: distance 0 at shift 0
    dist, shift = panorama_distance(desc, np.stack([desc, np.roll(desc, 45, axis=1)]))
    assert dist[0] == pytest.approx(0.0, abs=1e-5) and shift.tolist() == [0, 135]
