"""Satellite map sources: tiles.csv folders, GeoTIFF, and flight.yaml's ``map:`` block.

Every malformed-input rule must raise a clear error naming the file, the line and
the field; round trips must be exact (PNG pixels, corners to the last bit).
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from vgnav.errors import FormatError, VgnavError
from vgnav.geo import LocalFrame
from vgnav.maps import (MapFormat, MapSource, MapTile, load_flight_map, load_map_source,
                        map_spec_from_flight_extra, read_tiles, write_tiles)
from vgnav.maps import tiles as tiles_mod
from vgnav.maps.geotiff import GEOTIFF_EXTRA_MESSAGE, read_geotiff, write_geotiff
from vgnav.maps.tiles import TILES_HEADER, tiles_from_enu_raster

HEADER = TILES_HEADER + "\n"


def _img(rng: np.random.Generator, w: int, h: int, color: bool = True) -> np.ndarray:
    shape = (h, w, 3) if color else (h, w)
    return rng.integers(0, 256, shape, dtype=np.uint8)


def _tiles(rng: np.random.Generator) -> list[MapTile]:
    return [MapTile("a.png", _img(rng, 40, 30), 34.001, -117.002, 34.0, -117.001),
            MapTile("sub/b, 2.png", _img(rng, 25, 50, color=False), 34.002, -117.001, 34.0005,
                    -117.0),
            MapTile('q"uote.jpg', _img(rng, 16, 16), 34.0004, -117.0004, 34.0001, -117.0001)]


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    return write_tiles(tmp_path / "map", _tiles(rng))


def _write_csv(folder: Path, body: str, header: str = HEADER) -> Path:
    folder.mkdir(exist_ok=True)
    (folder / "t.png").write_bytes(cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes())
    (folder / "tiles.csv").write_text(header + body)
    return folder


def test_write_read_round_trip_exact(folder: Path) -> None:
    rng = np.random.default_rng(0)
    want = _tiles(rng)
    src = read_tiles(folder)
    assert src.format is MapFormat.TILES and src.path == folder
    assert [t.name for t in src.tiles] == [t.name for t in want]
    for got, exp in zip(src.tiles, want):
        assert got.corners == exp.corners            # bit-exact (repr round trip)
        if exp.name.endswith(".png"):
            np.testing.assert_array_equal(got.image, exp.image)
        else:                                          # JPEG: lossy but close
            assert got.image.shape == exp.image.shape
        assert len(got.digest) == 64
    # the header is the one other tools use, and names with a comma/quote are quoted
    text = (folder / "tiles.csv").read_text().splitlines()
    assert text[0] == TILES_HEADER
    assert text[2].startswith('"sub/b, 2.png"') and text[3].startswith('"q""uote.jpg"')


def test_reads_csv_path_and_quoted_names(tmp_path: Path) -> None:
    d = _write_csv(tmp_path / "m", '"t.png", 10.5, 20.25, 10.0, 21.0\n')
    src = read_tiles(d / "tiles.csv")
    assert src.tiles[0].name == "t.png"
    assert src.tiles[0].corners == (10.5, 20.25, 10.0, 21.0)
    assert src.latlon_bounds() == (10.0, 20.25, 10.5, 21.0)


def test_tile_pixel_latlon_convention() -> None:
    t = MapTile("x.png", np.zeros((10, 20), np.uint8), 1.0, 2.0, 0.0, 4.0)
    # the outer corners are at pixel coordinates (-0.5, -0.5) and (W - 0.5, H - 0.5)
    lat, lon = t.pixel_to_latlon(np.array([-0.5, 19.5]), np.array([-0.5, 9.5]))
    np.testing.assert_allclose(lat, [1.0, 0.0])
    np.testing.assert_allclose(lon, [2.0, 4.0])
    c, r = t.latlon_to_pixel(np.array([0.55]), np.array([3.05]))
    np.testing.assert_allclose([c[0], r[0]], [(1.05 / 2.0) * 20 - 0.5, 0.45 * 10 - 0.5])


@pytest.mark.parametrize("body, line, field, words", [
    ("t.png,abc,20,10,21\n", 2, "Top_left_lat", "not a number"),
    ("t.png,10,20,10,21\nt.png,10.5,20,nan,21\n", 3, "Bottom_right_lat", "not finite"),
    ("t.png,95,20,10,21\n", 2, "Top_left_lat", "outside [-90, 90]"),
    ("t.png,10,200,9,201\n", 2, "Top_left_lon", "outside [-180, 180]"),
    ("t.png,10,20,9,181\n", 2, "Bottom_right_long", "outside [-180, 180]"),
    ("t.png,9,20,10,21\n", 2, "Bottom_right_lat", "north of"),
    ("t.png,10,21,9,20\n", 2, "Bottom_right_long", "west of"),
    ("t.png,10,20,9\n", 2, "Bottom_right_long", "missing"),
    ("t.png,10,20,9,21\nnone.png,10,20,9,21\n", 3, "Filename", "not found"),
    ('"t.png,10,20,9,21\n', 2, None, "quoted"),
])
def test_bad_rows_name_file_line_field(tmp_path: Path, body: str, line: int, field, words) -> None:
    d = _write_csv(tmp_path / "m", body)
    with pytest.raises(FormatError) as err:
        read_tiles(d)
    e = err.value
    assert e.path == d / "tiles.csv"
    assert e.line == line
    assert e.field == field
    assert words in str(e)
    assert str(e).startswith(f"{d / 'tiles.csv'}:{line}")


def test_unreadable_image(tmp_path: Path) -> None:
    d = _write_csv(tmp_path / "m", "t.png,10,20,9,21\nbad.jpg,10,20,9,21\n")
    (d / "bad.jpg").write_bytes(b"this is not a jpeg")
    with pytest.raises(FormatError, match="not a readable PNG or JPEG") as err:
        read_tiles(d)
    assert (err.value.line, err.value.field) == (3, "Filename")


def test_bad_header_empty_and_missing(tmp_path: Path) -> None:
    d = _write_csv(tmp_path / "a", "t.png,10,20,9,21\n", header="Filename,lat,lon,lat2,lon2\n")
    with pytest.raises(FormatError, match="Top_left_lat") as err:
        read_tiles(d)
    assert err.value.line == 1
    d = _write_csv(tmp_path / "b", "", header=HEADER)
    with pytest.raises(FormatError, match="no data rows"):
        read_tiles(d)
    (tmp_path / "c").mkdir()
    with pytest.raises(FormatError, match="file not found") as err:
        read_tiles(tmp_path / "c")
    assert err.value.path == tmp_path / "c" / "tiles.csv"
    with pytest.raises(VgnavError, match="map folder not found"):
        read_tiles(tmp_path / "nowhere")


def test_write_tiles_rejects_bad_names(tmp_path: Path) -> None:
    img = np.zeros((4, 4), np.uint8)
    for name in ("../x.png", "/abs.png", "a.bmp", " a.png", "a\nb.png"):
        with pytest.raises(ValueError):
            write_tiles(tmp_path / "m", [MapTile(name, img, 1.0, 0.0, 0.0, 1.0)])
    with pytest.raises(ValueError, match="unique"):
        write_tiles(tmp_path / "m", [MapTile("a.png", img, 1.0, 0.0, 0.0, 1.0)] * 2)
    assert not (tmp_path / "m").exists()


def test_write_tiles_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                               folder: Path) -> None:
    rng = np.random.default_rng(1)
    calls = {"n": 0}
    real = tiles_mod._encode

    def failing(tile, q):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full")
        return real(tile, q)

    monkeypatch.setattr(tiles_mod, "_encode", failing)
    with pytest.raises(OSError):
        write_tiles(tmp_path / "new", _tiles(rng))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map"]   # no folder, no temp left
    before = (folder / "tiles.csv").read_bytes()
    calls["n"] = 0
    with pytest.raises(OSError):
        write_tiles(folder, _tiles(rng))
    assert (folder / "tiles.csv").read_bytes() == before          # old index untouched
    assert not [p for p in folder.rglob("*.tmp")]


def test_tile_validation() -> None:
    img = np.zeros((4, 4), np.uint8)
    with pytest.raises(ValueError, match="north-west"):
        MapTile("a.png", img, 0.0, 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="uint8"):
        MapTile("a.png", img.astype(np.float32), 1.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        MapSource(())


def test_digest_tracks_content(folder: Path) -> None:
    a = read_tiles(folder).digest()
    assert a == read_tiles(folder).digest()
    img = cv2.imread(str(folder / "a.png"))
    img[0, 0] ^= 1
    cv2.imwrite(str(folder / "a.png"), img)
    assert read_tiles(folder).digest() != a


def test_tiles_from_enu_raster_samples_right_places() -> None:
    """Each tile pixel holds the raster value at its own lat/lon (pyproj), bilinear."""
    frame = LocalFrame(47.0, 8.0, 500.0)
    gsd, e0, n0 = 1.0, -100.0, 80.0
    cc, rr = np.meshgrid(np.arange(200), np.arange(160))
    raster = (cc + 0.5 * rr).astype(np.float32)               # linear: bilinear is exact
    img = np.clip(raster, 0, 255).astype(np.uint8)
    tiles = tiles_from_enu_raster(np.clip(img, 0, 255), e0, n0, gsd, frame, tile_px=64)
    assert len(tiles) > 4
    for t in tiles[:3]:
        h, w = t.image.shape
        c, r = np.meshgrid(np.arange(w), np.arange(h))
        lat, lon = t.pixel_to_latlon(c, r)
        e, n, _ = frame.to_enu(lat, lon, np.full(lat.shape, 500.0))
        col, row = (e - e0) / gsd - 0.5, (n0 - n) / gsd - 0.5
        expect = col + 0.5 * row
        ok = expect < 250
        assert np.abs(t.image[ok] - expect[ok]).max() <= 1.0


# ------------------------------------------------------------------- GeoTIFF

def test_geotiff_round_trip(tmp_path: Path) -> None:
    pytest.importorskip("tifffile")
    rng = np.random.default_rng(2)
    for color in (True, False):
        tile = MapTile("x.tif", _img(rng, 30, 20, color), 34.01, -117.02, 34.0, -117.0)
        p = write_geotiff(tmp_path / f"m{color}.tif", tile)
        src = load_map_source(p, MapFormat.GEOTIFF)
        assert src.format is MapFormat.GEOTIFF
        (got,) = src.tiles
        np.testing.assert_array_equal(got.image, tile.image)
        np.testing.assert_allclose(got.corners, tile.corners, rtol=0, atol=1e-12)


def _raw_geotiff(path: Path, keys: tuple, tie=(0, 0, 0, 10.0, 50.0, 0), scale=(0.001, 0.001, 0),
                 extra=()) -> Path:
    tifffile = pytest.importorskip("tifffile")
    tags = [(33550, "d", 3, scale, True), (33922, "d", len(tie), tie, True),
            (34735, "H", len(keys), keys, True), *extra]
    tifffile.imwrite(path, np.zeros((10, 20), np.uint8), extratags=tags)
    return path


def test_geotiff_pixel_is_point_and_rejections(tmp_path: Path) -> None:
    geo = (1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 2, 2048, 0, 1, 4326)
    src = read_geotiff(_raw_geotiff(tmp_path / "p.tif", geo))
    # PixelIsPoint: the tie point is pixel (0, 0)'s centre -> outer corner half a pixel out
    np.testing.assert_allclose(src.tiles[0].corners, (50.0005, 9.9995, 49.9905, 10.0195))
    projected = (1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 32632)
    with pytest.raises(FormatError, match="EPSG:32632") as err:
        read_geotiff(_raw_geotiff(tmp_path / "u.tif", projected))
    assert err.value.field == "GTModelTypeGeoKey"
    nad = (1, 1, 0, 2, 1024, 0, 1, 2, 2048, 0, 1, 4267)
    with pytest.raises(FormatError, match="expected 4326"):
        read_geotiff(_raw_geotiff(tmp_path / "n.tif", nad))
    with pytest.raises(FormatError, match="only one tie point"):
        read_geotiff(_raw_geotiff(tmp_path / "t.tif", geo, tie=(0, 0, 0, 10, 50, 0) * 2))
    tifffile = pytest.importorskip("tifffile")
    tifffile.imwrite(tmp_path / "plain.tif", np.zeros((4, 4), np.uint8))
    with pytest.raises(FormatError, match="ModelPixelScaleTag"):
        read_geotiff(tmp_path / "plain.tif")
    (tmp_path / "junk.tif").write_bytes(b"not a tiff at all")
    with pytest.raises(FormatError, match="not a readable TIFF"):
        read_geotiff(tmp_path / "junk.tif")
    with pytest.raises(FormatError, match="file not found"):
        read_geotiff(tmp_path / "none.tif")


def test_geotiff_without_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "tifffile", None)   # import tifffile -> ImportError
    with pytest.raises(VgnavError) as err:
        load_map_source(tmp_path / "x.tif", MapFormat.GEOTIFF)
    assert str(err.value) == GEOTIFF_EXTRA_MESSAGE
    assert "pip install vgnav[geotiff]" in GEOTIFF_EXTRA_MESSAGE


# ------------------------------------------------------------------- flight.yaml map block

def test_map_spec_from_flight_extra(tmp_path: Path, folder: Path) -> None:
    flight = tmp_path / "flight"
    flight.mkdir()
    (flight / "sat.tif").write_bytes(b"")
    spec = map_spec_from_flight_extra({"map": {"path": "../map", "format": "tiles"}}, flight)
    assert spec == (flight / "../map", MapFormat.TILES)
    assert map_spec_from_flight_extra({"map": {"path": "sat.tif"}}, flight) == (
        flight / "sat.tif", MapFormat.GEOTIFF)
    assert map_spec_from_flight_extra({"map": {"path": str(folder)}}, flight)[1] is MapFormat.TILES
    assert map_spec_from_flight_extra({"map": {"path": "sat.tif", "format": " GeoTIFF "}},
                                      flight)[1] is MapFormat.GEOTIFF
    src = load_flight_map({"map": {"path": "../map"}}, flight)
    assert len(src.tiles) == 3


@pytest.mark.parametrize("extra, field, words", [
    ({"map": "tiles"}, "map", "expected a mapping"),
    ({"map": {"path": "x", "fmt": "tiles"}}, "map.fmt", "unknown key"),
    ({"map": {"format": "tiles"}}, "map.path", "non-empty path"),
    ({"map": {"path": 3}}, "map.path", "non-empty path"),
    ({"map": {"path": "../map", "format": "png"}}, "map.format", "expected one of tiles, geotiff"),
    ({"map": {"path": "nowhere"}}, "map.path", "not found"),
    ({"map": {"path": "sat.tif", "format": "tiles"}}, "map.path", "folder holding tiles.csv"),
    ({"map": {"path": "../map", "format": "geotiff"}}, "map.path", "expects a .tif"),
])
def test_map_spec_errors(tmp_path: Path, folder: Path, extra: dict, field: str, words: str) -> None:
    flight = tmp_path / "flight"
    flight.mkdir()
    (flight / "sat.tif").write_bytes(b"")
    with pytest.raises(FormatError) as err:
        map_spec_from_flight_extra(extra, flight)
    assert err.value.path == flight / "flight.yaml"
    assert err.value.field == field
    assert words in str(err.value)


def test_map_spec_missing(tmp_path: Path) -> None:
    with pytest.raises(VgnavError, match="no 'map' entry"):
        map_spec_from_flight_extra({"other": 1}, tmp_path)
    with pytest.raises(TypeError):
        load_map_source(tmp_path, "tiles")  # type: ignore[arg-type]
