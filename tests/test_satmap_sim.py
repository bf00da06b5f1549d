"""Simulated satellite map: looks different from the views, is aligned with them, tiles georeferenced."""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.geo import LocalFrame
from vgnav.sim import satmap_sim
from vgnav.sim.satmap_sim import (
    TILES_CSV, TILES_HEADER, SatMapConfig, map_yaml_block, satellite_rendition, write_satellite_map,
    write_satellite_tiles,
)
from vgnav.sim.scenarios import SURVEY_ORIGIN
from vgnav.sim.terrain import (
    LandCover, Surface, TerrainConfig, TerrainScene, TerrainSpec, build_terrain, paint,
)
from vgnav.vision.render import GroundTexture

SMALL = TerrainConfig(block_size=(140.0, 200.0), field_size=(50.0, 90.0))


@pytest.fixture(scope="module")
def terrain():
    return build_terrain((-300.0, 300.0, -240.0, 240.0), 0.26, np.random.default_rng(21), SMALL)


@pytest.fixture(scope="module")
def rendition(terrain):
    return satellite_rendition(terrain, np.random.default_rng(22))


def _gray(img):
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)


def _edges(img):
    g = cv2.GaussianBlur(_gray(img), (0, 0), 1.0)
    return np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


def _ncc(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / math.sqrt((a * a).sum() * (b * b).sum()))


def _view_at_map_gsd(terrain, shape):
    """The view texture area-averaged to the map grid (k = 2 texels per map pixel)."""
    k = 2
    img = terrain.texture.image[:shape[0] * k, :shape[1] * k]
    return cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)


def test_rendition_differs_but_is_aligned(terrain, rendition):
    img, east0, north0, gsd = rendition
    assert (east0, north0, gsd) == (terrain.texture.east0, terrain.texture.north0, 0.52)
    # Painted at 0.26 m/px on ceil(side / 0.26) texels, then 2 x 2 area-averaged.
    assert img.shape == (math.ceil(480 / 0.26) // 2, math.ceil(600 / 0.26) // 2, 3) == (923, 1154, 3)
    view = _view_at_map_gsd(terrain, img.shape)
    # Different looking: grey levels far from identical.
    assert _ncc(_gray(view), _gray(img)) < 0.75
    # ...yet aligned: the edge maps correlate at zero offset (phase correlation). Shadows cast
    # by another sun move some edges, a fraction of a pixel on average.
    hann = cv2.createHanningWindow(img.shape[1::-1], cv2.CV_32F)
    (dx, dy), response = cv2.phaseCorrelate(_edges(view), _edges(img), hann)
    assert math.hypot(dx, dy) < 0.35 and response > 0.05
    # With the views' sun, everything else changed, the offset is ~0.
    same_sun = SatMapConfig(sun_azimuth_deg=terrain.spec.sun_azimuth_deg,
                            sun_elevation_deg=terrain.spec.sun_elevation_deg)
    img2 = satellite_rendition(terrain, np.random.default_rng(7), same_sun)[0]
    (dx, dy), _ = cv2.phaseCorrelate(_edges(view), _edges(img2), hann)
    assert math.hypot(dx, dy) < 0.12
    # The same measurement sees a known shift of the rendition (the check can fail).
    shifted = np.roll(img, (3, -2), axis=(0, 1))
    (sx, sy), _ = cv2.phaseCorrelate(_edges(view), _edges(shifted), hann)
    assert sx == pytest.approx(-2.0, abs=0.3) and sy == pytest.approx(3.0, abs=0.3)


def test_shadows_point_the_other_way():
    """One 10 x 10 m, 8 m tall building on grass: its shadow lies on the views' shadow side in the
    view texture and on the other sun's side in the map."""
    ext = (-40.0, 40.0, -40.0, 40.0)
    grass = np.array([[[64, 146, 92], [80, 150, 130], [80, 150, 130]]], np.float32)
    params = np.array([[0, 0, 0, 0, 0, 0, 0, 1.0]], np.float32)
    building = np.array([[0.0, 0.0, 10.0, 10.0, 0.0, 8.0, 1.0, 180.0, 180.0, 180.0]])
    square = np.array([[-40, -40], [40, -40], [40, 40], [-40, 40]], float)
    spec = TerrainSpec(ext, np.array([Surface.GRASS], np.uint8), np.array([LandCover.GRASS], np.uint8),
                       params, grass, [(0, 0, square, 0.0)],
                       building, np.zeros((0, 7)), np.zeros((0, 8)), np.zeros((0, 5)), [], 140.0, 52.0)
    image, labels = paint(spec, 0.26, np.random.default_rng(0))
    scene = TerrainScene(GroundTexture(image, -40.0, 40.0, 0.26), labels, spec)
    cfg = SatMapConfig(sun_azimuth_deg=215.0, sun_elevation_deg=36.0)
    img, east0, north0, gsd = satellite_rendition(scene, np.random.default_rng(1), cfg)

    def gray_at(im, g, e, n):
        c, r = (e - east0) / g - 0.5, (north0 - n) / g - 0.5
        return float(cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)[int(round(r)), int(round(c))])

    # 2 m beyond the footprint edge, along each sun's shadow direction (compass az + 180 deg).
    def beside(az_deg):
        d = -np.array([math.sin(math.radians(az_deg)), math.cos(math.radians(az_deg))])
        t = 5.0 / max(abs(d[0]), abs(d[1]))
        return d * (t + 2.0)
    old, new, away = beside(140.0), beside(215.0), beside(320.0)  # away: toward the views' sun
    view = scene.texture.image
    assert gray_at(view, 0.26, *old) < 0.7 * gray_at(view, 0.26, *new)
    assert gray_at(img, gsd, *new) < 0.7 * gray_at(img, gsd, *old)
    assert gray_at(img, gsd, *old) > 0.9 * gray_at(img, gsd, *away)  # the old side is lit in the map


def test_rendition_changes_colours_per_land_cover(terrain, rendition):
    img = rendition[0]
    view = _view_at_map_gsd(terrain, img.shape)
    labels = terrain.labels[:img.shape[0] * 2:2, :img.shape[1] * 2:2]
    changed = {}
    for lab in (LandCover.CROP, LandCover.GRASS, LandCover.TREES, LandCover.WATER):
        m = cv2.erode((labels == lab).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert m.sum() > 200, lab
        changed[lab] = float(np.linalg.norm(view[m].mean(0) - img[m].mean(0).astype(float)))
    assert all(v > 8.0 for v in changed.values()), changed


def test_rendition_is_deterministic(terrain, rendition):
    again = satellite_rendition(terrain, np.random.default_rng(22))
    assert np.array_equal(again[0], rendition[0])
    other = satellite_rendition(terrain, np.random.default_rng(23))
    assert not np.array_equal(other[0], rendition[0])


def test_user_map_rendition_keeps_the_georeference():
    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur(rng.integers(0, 255, (400, 500, 3), dtype=np.uint8), (0, 0), 2.0)
    scene = TerrainScene.from_map_image(base, east0=-50.0, north0=40.0, gsd=0.3)
    img, e0, n0, gsd = satellite_rendition(scene, np.random.default_rng(1), SatMapConfig(gsd=0.6))
    assert (e0, n0, gsd) == (-50.0, 40.0, 0.6) and img.shape == (200, 250, 3)
    ref = cv2.resize(base, (250, 200), interpolation=cv2.INTER_AREA)
    (dx, dy), _ = cv2.phaseCorrelate(_edges(ref), _edges(img))
    assert abs(dx) < 0.2 and abs(dy) < 0.2


def _read_csv(path: Path):
    lines = path.read_text(encoding="utf-8").splitlines()
    rows = []
    for line in lines[1:]:
        name, *vals = line.split(",")
        rows.append((name, *map(float, vals)))
    return lines[0], lines[1:], rows


def _dot_map(shape=(1000, 1400), gsd=0.5, east0=9600.0, north0=300.0, spacing=40.0, sigma=1.2):
    """A dark ENU raster with Gaussian dots (sigma [px]) centred on known ENU points."""
    h, w = shape
    img = np.full((h, w), 30.0, np.float32)
    rr, cc = np.mgrid[-6:7, -6:7]
    rng = np.random.default_rng(0)
    pts = []
    for n in np.arange(north0 - 20.0, north0 - h * gsd + 20.0, -spacing):
        for e in np.arange(east0 + 20.0, east0 + w * gsd - 20.0, spacing):
            e, n = e + rng.uniform(-2, 2), n + rng.uniform(-2, 2)
            c, r = (e - east0) / gsd - 0.5, (north0 - n) / gsd - 0.5
            ci, ri = int(round(c)), int(round(r))
            img[ri - 6:ri + 7, ci - 6:ci + 7] += 200.0 * np.exp(
                -((cc + ci - c) ** 2 + (rr + ri - r) ** 2) / (2 * sigma ** 2))
            pts.append((e, n))
    return cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR), np.array(pts)


def _blobs(tile):
    """Sub-pixel centroids (u, v) of the dots wholly inside a tile."""
    g = tile[..., 0].astype(float) - 30.0
    n_lab, _, stats, _ = cv2.connectedComponentsWithStats((g > 60).astype(np.uint8))
    out = []
    for k in range(1, n_lab):
        x, y, bw, bh, _ = stats[k]
        u0, v0 = x + bw // 2, y + bh // 2
        if u0 < 6 or v0 < 6 or u0 + 7 > g.shape[1] or v0 + 7 > g.shape[0]:
            continue  # cut by the tile edge
        win = np.clip(g[v0 - 6:v0 + 7, u0 - 6:u0 + 7], 0, None)
        yy, xx = np.mgrid[v0 - 6:v0 + 7, u0 - 6:u0 + 7]
        out.append(((win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()))
    return out


def test_tiles_georeference_each_pixel_by_pyproj(tmp_path):
    """High latitude, ~10 km east of the origin: the lat/lon grid turns ~0.25 deg from ENU."""
    frame = LocalFrame(70.0, 20.0, 50.0)
    gsd, east0, north0 = 0.5, 9600.0, 300.0
    img, dots = _dot_map(gsd=gsd, east0=east0, north0=north0)
    recs = write_satellite_tiles(tmp_path / "map", img, east0, north0, gsd, frame, tile_px=768)
    header, raw, rows = _read_csv(tmp_path / "map" / TILES_CSV)
    assert header == TILES_HEADER
    assert all(line.startswith('"tile_') and line.split(",")[0].endswith('.png"') for line in raw)
    assert len(rows) == len(recs) == 4
    sizes = {(r.width, r.height) for r in recs}
    assert (768, 768) in sizes and len(sizes) == 4  # smaller tiles at the east and south edges
    alt = frame.origin.alt
    found, naive = [], []
    for name, lat_tl, lon_tl, lat_br, lon_br in rows:
        tile = cv2.imread(str(tmp_path / "map" / name.strip('"')))
        h, w = tile.shape[:2]
        tl = np.array(frame.to_enu(lat_tl, lon_tl, alt)[:2])
        br = np.array(frame.to_enu(lat_br, lon_br, alt)[:2])
        for u, v in _blobs(tile):
            lat = lat_tl + (v + 0.5) / h * (lat_br - lat_tl)   # the north-up lat/lon pixel grid
            lon = lon_tl + (u + 0.5) / w * (lon_br - lon_tl)
            found.append(frame.to_enu(lat, lon, alt)[:2])
            # What a tile cut straight from the ENU raster would claim (ENU-aligned, linear).
            naive.append((tl[0] + (u + 0.5) / w * (br[0] - tl[0]), tl[1] + (v + 0.5) / h * (br[1] - tl[1])))
    found, naive = np.array(found), np.array(naive)
    assert len(found) > 0.8 * len(dots)

    def error(p):
        return np.min(np.hypot(p[:, None, 0] - dots[:, 0], p[:, None, 1] - dots[:, 1]), axis=1)
    assert np.max(error(found)) < 0.1 * gsd
    assert np.max(error(naive)) > 0.5 * gsd  # the geodesy matters here: the check can fail


def test_tile_corners_round_trip_to_enu(tmp_path, rendition):
    img, east0, north0, gsd = rendition
    frame = LocalFrame.from_origin(SURVEY_ORIGIN)
    recs = write_satellite_tiles(tmp_path / "tiles", img, east0, north0, gsd, frame, tile_px=256)
    _, raw, rows = _read_csv(tmp_path / "tiles" / TILES_CSV)
    alt = frame.origin.alt
    e1, n0 = east0 + img.shape[1] * gsd, north0 - img.shape[0] * gsd
    for rec, (name, lat_tl, lon_tl, lat_br, lon_br) in zip(recs, rows):
        assert name == f'"{rec.filename}"'
        assert cv2.imread(str(tmp_path / "tiles" / rec.filename)).shape == (rec.height, rec.width, 3)
        tl = np.array(frame.to_enu(lat_tl, lon_tl, alt)[:2])
        br = np.array(frame.to_enu(lat_br, lon_br, alt)[:2])
        # The tile spans its pixel count at the map gsd, within a pixel, and lies on the map.
        assert abs((br[0] - tl[0]) - rec.width * gsd) < gsd and abs((tl[1] - br[1]) - rec.height * gsd) < gsd
        for e, n in (tl, br):
            assert east0 - gsd < e < e1 + gsd and n0 - gsd < n < north0 + gsd
    # The outer corners of the tile set are the map's corners, within a pixel.
    tl0 = np.array(frame.to_enu(rows[0][1], rows[0][2], alt)[:2])
    brN = np.array(frame.to_enu(rows[-1][3], rows[-1][4], alt)[:2])
    assert np.all(np.abs(tl0 - [east0, north0]) < gsd) and np.all(np.abs(brN - [e1, n0]) < gsd)
    # Neighbours share their edges exactly.
    by_name = {r.filename: r for r in recs}
    assert by_name["tile_000_000.png"].bottom_right_lat == by_name["tile_001_000.png"].top_left_lat
    assert by_name["tile_000_000.png"].bottom_right_lon == by_name["tile_000_001.png"].top_left_lon


def test_tiles_write_atomically(tmp_path, monkeypatch):
    frame = LocalFrame.from_origin(SURVEY_ORIGIN)
    img = np.full((300, 400, 3), 90, np.uint8)
    out = tmp_path / "map"
    write_satellite_tiles(out, img, 0.0, 0.0, 0.5, frame, tile_px=128)
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(VgnavError, match="not empty"):
        write_satellite_tiles(out, img, 0.0, 0.0, 0.5, frame, tile_px=128)
    calls = []
    real = cv2.imwrite

    def failing(path, image, *a):
        calls.append(path)
        return False if len(calls) == 3 else real(path, image, *a)
    monkeypatch.setattr(satmap_sim.cv2, "imwrite", failing)
    with pytest.raises(VgnavError, match="could not write"):
        write_satellite_tiles(out, img, 0.0, 0.0, 0.5, frame, tile_px=64, overwrite=True)
    monkeypatch.undo()
    assert sorted(p.name for p in out.iterdir()) == before          # untouched
    assert [p.name for p in tmp_path.iterdir()] == ["map"]          # no temp left behind
    write_satellite_tiles(out, img, 0.0, 0.0, 0.5, frame, tile_px=256, overwrite=True)
    assert len(list(out.glob("*.png"))) == 4 and (out / TILES_CSV).is_file()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(VgnavError, match="without tiles.csv"):
        write_satellite_tiles(tmp_path / "other", img, 0.0, 0.0, 0.5, frame, overwrite=True)


def test_write_satellite_map_and_yaml_block(tmp_path, terrain):
    cfg = SatMapConfig(tile_px=512)
    recs = write_satellite_map(tmp_path / "flight" / "map", terrain, LocalFrame.from_origin(SURVEY_ORIGIN),
                               np.random.default_rng(3), cfg)
    assert len(recs) == 6  # 1154 x 923 px in 512 px tiles
    assert map_yaml_block("map") == {"map": {"path": "map", "format": "tiles"}}
    with pytest.raises(VgnavError, match="relative"):
        map_yaml_block("/abs/map")


@pytest.mark.parametrize("field, value", [("gsd", 0.0), ("season_shift", 1.5), ("jpeg_quality", 101),
                                          ("haze", 1.0), ("tile_px", 4)])
def test_bad_config_is_a_clear_error(field, value):
    with pytest.raises(VgnavError, match=field):
        SatMapConfig(**{field: value})
