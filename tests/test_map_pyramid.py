"""The north-up ENU map pyramid: geometry against pyproj, exact resampling, cache, queries."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyproj
import pytest

from vgnav.geo import LocalFrame
from vgnav.maps import pyramid as pyramid_mod
from vgnav.maps.pyramid import MapPyramid, PyramidConfig, orientation_blocks
from vgnav.maps.tiles import MapSource, MapTile, tiles_from_enu_raster, write_tiles, read_tiles

LAT0, LON0, ALT0 = 46.5, 7.25, 600.0
SQ_DEG = 2e-4           # checkerboard square: 2e-4 deg (~22 m north, ~15 m east)


def _checker_tile(name: str, lat_n: float, lon_w: float, n_sq_lat: int, n_sq_lon: int,
                  px_per_sq: int, phase: int) -> MapTile:
    """A checkerboard whose square corners lie at known lat/lon (multiples of SQ_DEG)."""
    r, c = np.meshgrid(np.arange(n_sq_lat * px_per_sq), np.arange(n_sq_lon * px_per_sq),
                       indexing="ij")
    val = ((r // px_per_sq + c // px_per_sq + phase) % 2) * 200 + 20
    img = np.repeat(val.astype(np.uint8)[:, :, None], 3, axis=2)
    return MapTile(name, img, lat_n, lon_w, lat_n - n_sq_lat * SQ_DEG, lon_w + n_sq_lon * SQ_DEG)


@pytest.fixture(scope="module")
def frame() -> LocalFrame:
    return LocalFrame(LAT0, LON0, ALT0)


@pytest.fixture(scope="module")
def checker(frame: LocalFrame) -> tuple[MapSource, MapPyramid]:
    lat_n, lon_w = LAT0 + 6 * SQ_DEG, LON0 - 6 * SQ_DEG
    # two tiles side by side with different pixel sizes (8 and 13 px per square)
    a = _checker_tile("a.png", lat_n, lon_w, 12, 6, 8, 0)
    b = _checker_tile("b.png", lat_n, lon_w + 6 * SQ_DEG, 12, 6, 13, 0)
    src = MapSource((a, b))
    return src, MapPyramid.build(src, frame, 1.0, config=PyramidConfig(max_levels=3,
                                                                       min_level_px=32))


def _enu_to_lla_reference(frame_lat: float, frame_lon: float, frame_alt: float,
                          e: np.ndarray, n: np.ndarray, u: np.ndarray) -> tuple:
    """Independent ENU -> geodetic: pyproj ECEF (EPSG:4978 <-> 4979) plus the textbook rotation."""
    to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x0, y0, z0 = to_ecef.transform(frame_lon, frame_lat, frame_alt)
    la, lo = math.radians(frame_lat), math.radians(frame_lon)
    rot = np.array([[-math.sin(lo), math.cos(lo), 0.0],
                    [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
                    [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)]])
    xyz = rot.T @ np.vstack([e, n, u]) + np.array([[x0], [y0], [z0]])
    lon, lat, h = to_ecef.transform(xyz[0], xyz[1], xyz[2], direction="INVERSE")
    return np.asarray(lat), np.asarray(lon), np.asarray(h)


def test_pixel_enu_latlon_against_pyproj(checker, frame: LocalFrame) -> None:
    _, pyr = checker
    rng = np.random.default_rng(0)
    for lv in pyr.levels:
        h, w = lv.shape
        xy = rng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5], (50, 2))
        en = pyr.pixel_to_en(xy, lv.index)
        # the pixel grid: centre of (c, r) at east0 + (c + .5) gsd, north0 - (r + .5) gsd
        np.testing.assert_allclose(en[:, 0], pyr.east0 + (xy[:, 0] + 0.5) * lv.gsd)
        np.testing.assert_allclose(en[:, 1], pyr.north0 - (xy[:, 1] + 0.5) * lv.gsd)
        np.testing.assert_allclose(pyr.en_to_pixel(en, lv.index), xy, atol=1e-9)
        ll = pyr.pixel_to_latlon(xy, lv.index)
        lat, lon, _ = _enu_to_lla_reference(LAT0, LON0, ALT0, en[:, 0], en[:, 1], np.zeros(50))
        np.testing.assert_allclose(ll[:, 0], lat, atol=1e-10)     # ~1e-5 m
        np.testing.assert_allclose(ll[:, 1], lon, atol=1e-10)
        back = pyr.latlon_to_pixel(ll, lv.index)
        assert np.abs(back - xy).max() < 1e-3 / lv.gsd             # < 1 mm (ground vs U = 0)


def test_levels_share_the_outer_corner(checker) -> None:
    _, pyr = checker
    assert len(pyr.levels) == 3
    for k, lv in enumerate(pyr.levels):
        assert lv.gsd == pytest.approx(pyr.gsd * 2 ** k)
        assert (lv.east0, lv.north0) == (pyr.east0, pyr.north0)
    l0, l1 = pyr.levels[0], pyr.levels[1]
    assert l1.shape == (l0.shape[0] // 2, l0.shape[1] // 2)
    # level-1 pixel c covers level-0 pixels 2c, 2c+1: centre at 2c + 0.5
    c = np.array([[3.0, 7.0]])
    np.testing.assert_allclose(l1.pixel_to_en(c), l0.pixel_to_en(2 * c + 0.5))


def test_resampling_is_exact_on_a_checkerboard(checker, frame: LocalFrame) -> None:
    """Every output pixel well inside a square has the square's colour (via pyproj)."""
    _, pyr = checker
    lv = pyr.levels[0]
    h, w = lv.shape
    c, r = np.meshgrid(np.arange(w), np.arange(h))
    en = lv.pixel_to_en(np.column_stack([c.ravel(), r.ravel()]))
    lat, lon, _ = _enu_to_lla_reference(LAT0, LON0, ALT0, en[:, 0], en[:, 1], np.zeros(len(en)))
    lat_n, lon_w = LAT0 + 6 * SQ_DEG, LON0 - 6 * SQ_DEG
    fi, fj = (lat_n - lat) / SQ_DEG, (lon - lon_w) / SQ_DEG
    inside = (fi > 0) & (fi < 12) & (fj > 0) & (fj < 12)
    expect = ((np.floor(fi) + np.floor(fj)) % 2) * 200 + 20
    # distance to the nearest square edge, in output pixels (~15-22 m squares, 1 m px)
    m_lat, m_lon = SQ_DEG * 111_000, SQ_DEG * 111_000 * math.cos(math.radians(LAT0))
    edge = np.minimum(np.abs(fi - np.round(fi)) * m_lat, np.abs(fj - np.round(fj)) * m_lon)
    far = inside & (edge > 1.5)
    got = lv.gray.ravel()
    assert far.sum() > 0.6 * inside.sum()
    np.testing.assert_array_equal(got[far], expect[far])
    # coverage: valid exactly where the tiles are (away from the border by a pixel)
    valid = lv.valid.ravel()
    assert valid[far].all()
    outside = ~inside & (np.minimum(np.abs(fi - np.clip(fi, 0, 12)),
                                    np.abs(fj - np.clip(fj, 0, 12))) * m_lon > 1.5)
    assert not valid[outside].any()
    np.testing.assert_array_equal(pyr.color[:, :, 0], lv.gray)   # gray tiles stay gray


def test_resampling_is_bilinear_exact_on_a_ramp(frame: LocalFrame) -> None:
    """A tile linear in lat/lon is reproduced to rounding at every output pixel."""
    n, m = 100, 150
    r, c = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    img = (c + r).astype(np.uint8)                            # integer ramp, max 248
    tile = MapTile("ramp.png", img, LAT0 + 5e-4, LON0 - 6e-4, LAT0 - 5e-4, LON0 + 6e-4)
    pyr = MapPyramid.build(MapSource((tile,)), frame, 1.5,
                           config=PyramidConfig(max_levels=1))
    lv = pyr.levels[0]
    hh, ww = lv.shape
    cc, rr = np.meshgrid(np.arange(ww), np.arange(hh))
    en = lv.pixel_to_en(np.column_stack([cc.ravel(), rr.ravel()]))
    lat, lon, _ = _enu_to_lla_reference(LAT0, LON0, ALT0, en[:, 0], en[:, 1], np.zeros(len(en)))
    tc, tr = tile.latlon_to_pixel(lat, lon)
    ok = (tc > 4) & (tc < m - 5) & (tr > 4) & (tr < n - 5)
    expect = tc + tr
    assert ok.sum() > 0.7 * ok.size
    # box filtering and bilinear sampling keep a linear function exact; OpenCV's 1/32-px
    # fixed-point coordinates and the final uint8 rounding leave at most ~0.6 grey levels
    assert np.abs(lv.gray.ravel()[ok].astype(float) - expect[ok]).max() <= 0.65


def test_fine_tiles_are_filtered_not_aliased(frame: LocalFrame) -> None:
    """A 1-px checker on a tile 8x finer than the GSD averages to mid-grey, not to noise."""
    r, c = np.meshgrid(np.arange(800), np.arange(800), indexing="ij")
    img = (((r + c) % 2) * 200 + 20).astype(np.uint8)
    tile = MapTile("fine.png", img, LAT0 + 4e-4, LON0 - 4e-4, LAT0 - 4e-4, LON0 + 4e-4)
    pyr = MapPyramid.build(MapSource((tile,)), frame, 0.8, config=PyramidConfig(max_levels=1))
    g = pyr.levels[0].gray[pyr.levels[0].valid]
    assert abs(float(np.median(g)) - 120) <= 3 and np.percentile(g, 99) - np.percentile(g, 1) < 20


def test_enu_raster_round_trip_through_tiles(frame: LocalFrame) -> None:
    """ENU raster -> lat/lon tiles (simulator path) -> pyramid at the same grid ~= raster."""
    rng = np.random.default_rng(3)
    low = rng.normal(size=(26, 26)).astype(np.float32)
    import cv2
    raster = np.clip(128 + 60 * cv2.resize(low, (400, 400), interpolation=cv2.INTER_CUBIC), 0,
                     255).astype(np.uint8)
    e0, n0, gsd = -200.0, 200.0, 1.0
    tiles = tiles_from_enu_raster(raster, e0, n0, gsd, frame, tile_px=128)
    pyr = MapPyramid.build(MapSource(tuple(tiles)), frame, gsd,
                           bounds_en=(e0, n0 - 400, e0 + 400, n0),
                           config=PyramidConfig(max_levels=1))
    lv = pyr.levels[0]
    assert lv.shape == (400, 400)
    inner = cv2.erode(lv.valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert inner.mean() > 0.95
    diff = np.abs(lv.gray.astype(int) - raster.astype(int))[inner]
    assert diff.max() <= 3 and diff.mean() < 0.7


def test_cache_reload_equals_fresh_build(tmp_path: Path, frame: LocalFrame,
                                         monkeypatch: pytest.MonkeyPatch, checker) -> None:
    src0, fresh = checker
    folder = write_tiles(tmp_path / "map", src0.tiles)
    src = read_tiles(folder)
    cfg = PyramidConfig(max_levels=3, min_level_px=32)
    built = MapPyramid.build(src, frame, 1.0, cache_dir=tmp_path / "cache", config=cfg)
    files = list((tmp_path / "cache").glob("vgnav_map_*.npz"))
    assert len(files) == 1

    def boom(*a, **k):
        raise AssertionError("rebuilt although cached")

    monkeypatch.setattr(pyramid_mod, "resample_source", boom)
    loaded = MapPyramid.build(read_tiles(folder), frame, 1.0, cache_dir=tmp_path / "cache",
                              config=cfg)
    for a, b, c in zip(loaded.levels, built.levels, fresh.levels):
        for name in ("gray", "valid", "kp_xy", "kp_size", "kp_angle", "kp_response", "kp_desc",
                     "hist_sat", "valid_sat"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))   # the cache
            # a fresh build from the in-memory tiles (float32 sums may differ in the last bit)
            np.testing.assert_allclose(getattr(a, name), getattr(c, name), rtol=1e-6, atol=0)
        assert (a.gsd, a.east0, a.north0, a.stride) == (b.gsd, b.east0, b.north0, b.stride)
    np.testing.assert_array_equal(loaded.color, fresh.color)
    assert loaded.bounds_en == fresh.bounds_en and loaded.config == cfg
    assert loaded.source_digest == src.digest()
    # another GSD, origin or config is another key
    keys = {MapPyramid.cache_key(src, frame, 1.0, None, cfg),
            MapPyramid.cache_key(src, frame, 1.5, None, cfg),
            MapPyramid.cache_key(src, LocalFrame(LAT0, LON0 + 1e-6, ALT0), 1.0, None, cfg),
            MapPyramid.cache_key(src, frame, 1.0, None, PyramidConfig())}
    assert len(keys) == 4
    # a corrupt cache file is rebuilt (and rewritten)
    monkeypatch.undo()
    files[0].write_bytes(b"garbage")
    again = MapPyramid.build(src, frame, 1.0, cache_dir=tmp_path / "cache", config=cfg)
    np.testing.assert_array_equal(again.levels[0].gray, fresh.levels[0].gray)
    assert MapPyramid.load(files[0]).levels[0].kp_desc.shape == fresh.levels[0].kp_desc.shape
    with pytest.raises(ValueError, match="another origin"):
        MapPyramid.load(files[0], frame=LocalFrame(0.0, 0.0, 0.0))


def test_keypoint_box_query_matches_brute_force(checker) -> None:
    _, pyr = checker
    lv = pyr.levels[0]
    assert len(lv.kp_xy) > 20
    assert np.all(np.diff(lv.kp_xy[:, 1]) >= 0)
    assert lv.kp_desc.dtype == np.uint8 and lv.kp_desc.shape[1] == 128
    box = (30.0, 20.0, 140.0, 120.0)
    got = np.sort(lv.keypoints_in_box(*box))
    x, y = lv.kp_xy[:, 0], lv.kp_xy[:, 1]
    want = np.flatnonzero((x >= box[0]) & (x < box[2]) & (y >= box[1]) & (y < box[3]))
    np.testing.assert_array_equal(got, want)


def test_orientation_integral_gives_window_histograms(checker) -> None:
    """Summed-area look-ups equal direct sums of the per-block histograms."""
    _, pyr = checker
    lv = pyr.levels[0]
    blocks = orientation_blocks(lv.gray, lv.valid, pyr.config)
    s = lv.hist_sat
    for (bx, by, bw, bh) in [(0, 0, 5, 7), (3, 4, 10, 2), (blocks.shape[1] - 6, 1, 6, 9)]:
        direct = blocks[by:by + bh, bx:bx + bw].sum(axis=(0, 1))
        via = s[by + bh, bx + bw] - s[by, bx + bw] - s[by + bh, bx] + s[by, bx]
        np.testing.assert_allclose(via, direct, rtol=1e-6, atol=1e-6)
    frac = lv.valid_fraction(np.array([0]), np.array([0]), 4, 4)[0]
    st = lv.stride
    assert frac == pytest.approx(lv.valid[:4 * st, :4 * st].mean())


def test_orientation_blocks_bin_the_gradient_direction() -> None:
    """A vertical edge puts its energy in the 0-deg bin, a 45-deg ramp in the 45-deg bin."""
    cfg = PyramidConfig(grad_sigma=0.0, grad_power=1.0, hist_bins=8, hist_stride=8)
    x, y = np.meshgrid(np.arange(64.0), np.arange(64.0))
    for img, peak in ((x * 2.0, 0), (y * 2.0, 4), ((x + y) * 1.5, 2)):
        h = orientation_blocks(img.astype(np.float32), None, cfg)[2:-2, 2:-2].sum(axis=(0, 1))
        assert int(np.argmax(h)) == peak
        assert h[peak] > 0.49 * h.sum()


def test_build_rejects_bad_arguments(checker, frame: LocalFrame) -> None:
    src, _ = checker
    with pytest.raises(ValueError, match="gsd"):
        MapPyramid.build(src, frame, 0.0)
    with pytest.raises(ValueError, match="bounds_en"):
        MapPyramid.build(src, frame, 1.0, bounds_en=(0, 0, -1, 1))
    with pytest.raises(ValueError, match="too small"):
        MapPyramid.build(src, frame, 100.0)
