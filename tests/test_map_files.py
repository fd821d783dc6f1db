"""map_server parity: PGM and PNG images (every PNG filter, colour type and depth),
the three modes, negate as a number or a boolean, flow and block YAML, clear
errors; the linear-time distance transform against brute force."""

import math
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from onboard.errors import ConfigError
from onboard.laser.distance_transform import distance_transform
from onboard.laser.map_files import read_map_image, read_map_yaml, unfilter
from onboard.laser.occupancy_map import load_map
from tools.common import shared_data


def _paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def _filter_rows(raw, bpp, kinds):
    """PNG-filter raw scanline bytes (H, N) with the given kinds per row (a plain reference encoder)."""
    h, n = raw.shape
    out = np.zeros((h, n + 1), np.uint8)
    for r in range(h):
        out[r, 0] = kinds[r]
        for i in range(n):
            a = int(raw[r, i - bpp]) if i >= bpp else 0
            b = int(raw[r - 1, i]) if r else 0
            c = int(raw[r - 1, i - bpp]) if r and i >= bpp else 0
            pred = (0, a, b, (a + b) // 2, _paeth(a, b, c))[kinds[r]]
            out[r, i + 1] = (int(raw[r, i]) - pred) % 256
    return out


def png_bytes(samples, colour, depth=8, kinds=None, palette=None, trns=None, seed=0):
    """A PNG of integer samples (H, W, C) with chosen per-row filters (random when None)."""
    h, w = samples.shape[:2]
    channels = samples.shape[2] if samples.ndim == 3 else 1
    flat = samples.reshape(h, w * channels)
    if depth == 16:
        raw = flat.astype(">u2").view(np.uint8).reshape(h, -1)
    elif depth == 8:
        raw = flat.astype(np.uint8)
    else:
        bits = ((flat[..., None] >> np.arange(depth - 1, -1, -1)) & 1).reshape(h, -1).astype(np.uint8)
        raw = np.packbits(bits, axis=1)
    bpp = max(1, channels * depth // 8)
    kinds = np.random.default_rng(seed).integers(0, 5, h) if kinds is None else np.asarray(kinds)
    data = _filter_rows(raw, bpp, kinds).tobytes()

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    out = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0))
    if palette is not None:
        out += chunk(b"PLTE", np.asarray(palette, np.uint8).tobytes())
    if trns is not None:
        out += chunk(b"tRNS", trns)
    return out + chunk(b"IDAT", zlib.compress(data)) + chunk(b"IEND", b"")


def _write(path, data):
    Path(path).write_bytes(data)
    return path


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 9), st.integers(1, 11), st.sampled_from([1, 2, 3, 4, 6]), st.integers(0, 2**31))
def test_png_unfiltering_every_filter_equals_the_reference(h, w, bpp, seed):
    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 256, (h, w * bpp), dtype=np.uint8)
    filtered = _filter_rows(raw, bpp, rng.integers(0, 5, h))
    np.testing.assert_array_equal(unfilter(filtered[:, 0], filtered[:, 1:], bpp), raw)


def test_png_colour_types_and_depths(tmp_path):
    rng = np.random.default_rng(1)
    grey = rng.integers(0, 256, (7, 9))
    shade, alpha = read_map_image(_write(tmp_path / "g.png", png_bytes(grey, 0)))
    np.testing.assert_allclose(shade, grey / 255)
    assert alpha is None
    rgb = rng.integers(0, 256, (5, 6, 3))
    shade, _ = read_map_image(_write(tmp_path / "rgb.png", png_bytes(rgb, 2)))
    np.testing.assert_allclose(shade, rgb.mean(axis=2) / 255)  # channels averaged, as map_server does
    rgba = rng.integers(0, 256, (4, 5, 4))
    shade, alpha = read_map_image(_write(tmp_path / "rgba.png", png_bytes(rgba, 6)))
    np.testing.assert_allclose(shade, rgba[..., :3].mean(axis=2) / 255)
    np.testing.assert_allclose(alpha, rgba[..., 3] / 255)
    g16 = rng.integers(0, 65536, (3, 4))
    shade, _ = read_map_image(_write(tmp_path / "g16.png", png_bytes(g16, 0, depth=16)))
    np.testing.assert_allclose(shade, g16 / 65535)
    bits = rng.integers(0, 2, (6, 13))
    shade, _ = read_map_image(_write(tmp_path / "b1.png", png_bytes(bits, 0, depth=1)))
    np.testing.assert_array_equal(shade, bits)
    index = rng.integers(0, 3, (4, 7))
    palette = [[0, 0, 0], [255, 255, 255], [30, 60, 90]]
    shade, alpha = read_map_image(_write(tmp_path / "p.png", png_bytes(index, 3, depth=4, palette=palette,
                                                                       trns=b"\xff\xff\x00")))
    np.testing.assert_allclose(shade, np.array([0.0, 1.0, 60 / 255])[index])
    np.testing.assert_array_equal(alpha, np.where(index == 2, 0.0, 1.0))


def test_pgm_8_and_16_bit_binary_and_text(tmp_path):
    p5 = _write(tmp_path / "a.pgm", b"P5\n# a comment\n3 2\n255\n" + bytes([0, 128, 255, 10, 20, 30]))
    np.testing.assert_allclose(read_map_image(p5)[0], np.array([[0, 128, 255], [10, 20, 30]]) / 255)
    p5_16 = _write(tmp_path / "b.pgm", b"P5 2 1 1000\n" + struct.pack(">HH", 250, 1000))
    np.testing.assert_allclose(read_map_image(p5_16)[0], [[0.25, 1.0]])
    p2 = _write(tmp_path / "c.pgm", b"P2\n2 2\n15\n0 15\n5 10\n")
    np.testing.assert_allclose(read_map_image(p2)[0], np.array([[0, 15], [5, 10]]) / 15)
    with pytest.raises(ConfigError, match="above its maxval"):
        read_map_image(_write(tmp_path / "d.pgm", b"P2 1 1 15\n16\n"))


@pytest.mark.parametrize("magic, name", [(b"\xff\xd8\xff\xe0", "JPEG"), (b"BM\x00\x00", "BMP"), (b"GIF89a", "GIF"),
                                         (b"hello", "starting")])
def test_an_unsupported_image_format_is_named(tmp_path, magic, name):
    with pytest.raises(ConfigError, match=f"unsupported map image format \\({name}"):
        read_map_image(_write(tmp_path / "m.img", magic + bytes(20)))


def test_damaged_pngs_are_one_line_errors(tmp_path):
    good = png_bytes(np.zeros((3, 3), int), 0)
    bad_crc = good[:40] + bytes([good[40] ^ 1]) + good[41:]
    for data, match in ((bad_crc, "CRC"), (good[:30], "truncated|not a complete"),
                        (good.replace(b"IDAT", b"IDAX"), "CRC|not a complete")):
        with pytest.raises(ConfigError, match=match):
            read_map_image(_write(tmp_path / "x.png", data))
    interlaced = bytearray(good)
    interlaced[28] = 1  # IHDR's interlace byte (then its CRC is wrong: rebuild it)
    ihdr = bytes(interlaced[12:29])
    interlaced[29:33] = struct.pack(">I", zlib.crc32(ihdr))
    with pytest.raises(ConfigError, match="interlaced"):
        read_map_image(_write(tmp_path / "i.png", bytes(interlaced)))


def _map(tmp_path, image_name, image_bytes, extra):
    _write(tmp_path / image_name, image_bytes)
    (tmp_path / "m.yaml").write_text(f"image: {image_name}\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\n{extra}")
    return load_map(tmp_path / "m.yaml", cache=False)


def test_modes_against_hand_computed_cells(tmp_path):
    # one row (the image's top = the map's top row): shades 0, 40, 128, 200, 255 and alpha 255, 255, 255, 0, 255
    values = np.array([[0, 40, 128, 200, 255]])
    alpha = np.array([[255, 255, 255, 0, 255]])
    la = np.stack([values, alpha], axis=-1)
    trinary = _map(tmp_path, "t.png", png_bytes(la, 4), "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    # p = 1 - v / 255: 1.0, 0.843, 0.498, 0.216, 0.0 -> obstacle, obstacle, unknown, unknown, free
    assert trinary.obstacle[0].tolist() == [True, True, False, False, False]
    assert trinary.known_free[0].tolist() == [False, False, False, False, True]
    scale = _map(tmp_path, "s.png", png_bytes(la, 4), "mode: scale\n")
    assert scale.obstacle[0].tolist() == [True, True, False, False, False]
    negated = _map(tmp_path, "n.png", png_bytes(la, 4), "negate: true\nmode: scale\n")  # p = v / 255; alpha 0: unknown
    assert negated.obstacle[0].tolist() == [False, False, False, False, True]
    assert negated.known_free[0].tolist() == [True, True, False, False, False]
    raw = _map(tmp_path, "r.png", png_bytes(np.array([[0, 19, 50, 66, 100, 101, 255]]), 0), "mode: raw\nnegate: 1\n")
    # raw: v percent; 0.19 < 0.196 free, 0.66 > 0.65 occupied, > 100 unknown; negate does not apply
    assert raw.obstacle[0].tolist() == [False, False, False, True, True, False, False]
    assert raw.known_free[0].tolist() == [True, True, False, False, False, False, False]
    assert _map(tmp_path, "f.png", png_bytes(la, 4), "negate: false\n").obstacle[0].tolist() == \
        trinary.obstacle[0].tolist()


def test_rows_run_bottom_up_and_pgm_and_png_agree(tmp_path):
    img = np.array([[0, 255, 255], [255, 255, 255]])  # an obstacle at the image's top left
    from_png = _map(tmp_path, "a.png", png_bytes(img, 0), "")
    from_pgm = _map(tmp_path, "a.pgm", b"P5 3 2 255\n" + bytes(img.ravel().tolist()), "")
    for m in (from_png, from_pgm):
        assert m.obstacle.tolist() == [[False, False, False], [True, False, False]]  # row 0 at the bottom
        assert m.obstacle_distance[0, 2] == pytest.approx(0.5 * math.hypot(1, 2))


def test_yaml_flow_block_booleans_and_comments(tmp_path):
    (tmp_path / "y.yaml").write_text(
        "# a nav2 map\nimage: 'my map.png'   # quoted\nmode: trinary\nresolution: 0.050000\norigin:\n  - -10.5\n"
        "  - 2\n  - 0.0\nnegate: false\noccupied_thresh: 0.65\nfree_thresh: .196\nmarkers:\n  - [1.0, 2.0]\n"
        "  - [3, 4]\n")
    meta = read_map_yaml(tmp_path / "y.yaml")
    assert meta == {"image": "my map.png", "mode": "trinary", "resolution": 0.05, "origin": [-10.5, 2, 0.0],
                    "negate": False, "occupied_thresh": 0.65, "free_thresh": 0.196, "markers": [[1.0, 2.0], [3, 4]]}
    (tmp_path / "flow.yaml").write_text("image: m.pgm\norigin: [-1, -2, 0]\nnegate: 1\n")
    assert read_map_yaml(tmp_path / "flow.yaml")["origin"] == [-1, -2, 0]
    for text, match in (("  - 1\n", "line 1: a list item outside a list"), ("a: [1, 2\n", "line 1: cannot read"),
                        ("nested:\n  key: 1\n", "line 2: nested mappings"), ("no colon\n", "line 1: expected")):
        (tmp_path / "bad.yaml").write_text(text)
        with pytest.raises(ConfigError, match=match):
            read_map_yaml(tmp_path / "bad.yaml")


def test_bad_negate_and_mode_are_named(tmp_path):
    png = png_bytes(np.zeros((2, 2), int), 0)
    with pytest.raises(ConfigError, match="'negate' must be 0, 1, true or false, got 2"):
        _map(tmp_path, "a.png", png, "negate: 2\n")
    with pytest.raises(ConfigError, match="'mode' must be one of trinary, scale, raw, got 'fancy'"):
        _map(tmp_path, "a.png", png, "mode: fancy\n")


def _brute_distance(obstacle):
    pts = np.argwhere(obstacle)
    if len(pts) == 0:
        return np.full(obstacle.shape, np.inf)
    yy, xx = np.indices(obstacle.shape)
    return np.sqrt(np.min((yy[..., None] - pts[:, 0]) ** 2 + (xx[..., None] - pts[:, 1]) ** 2, axis=2))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 30), st.integers(1, 30), st.floats(0.0, 0.4), st.integers(0, 2**31))
def test_distance_transform_equals_brute_force(h, w, density, seed):
    obstacle = np.random.default_rng(seed).random((h, w)) < density
    got = distance_transform(obstacle)
    assert got.dtype == np.float32 and got.shape == (h, w)
    np.testing.assert_allclose(got, _brute_distance(obstacle), rtol=1e-6)


def test_distance_transform_of_a_single_obstacle_and_of_none():
    grid = np.zeros((5, 7), bool)
    assert np.isinf(distance_transform(grid)).all()
    grid[4, 0] = True
    np.testing.assert_allclose(distance_transform(grid), _brute_distance(grid), rtol=1e-6)


@pytest.mark.skipif(shared_data("maps") is None, reason="../shared/data/maps not present")
@pytest.mark.parametrize("name", ["levine", "turtlebot3_world", "depot"])
def test_the_shared_maps_load(name, tmp_path):
    import shutil

    src = shared_data("maps")
    for f in src.glob(f"{name}.*"):
        shutil.copy(f, tmp_path / f.name)  # the shared folder is read-only: the fields cache goes here
    m = load_map(tmp_path / f"{name}.yaml")
    assert m.obstacle.any() and m.known_free.any() and m.obstacle_distance.dtype == np.float32
    assert (m.obstacle_distance[m.obstacle] == 0).all() and (m.obstacle_distance[~m.obstacle] > 0).all()


def test_a_nearly_symmetric_map_is_detected(tmp_path):
    """A ring of walls looks the same turned by 180 deg; an L-shaped room does not."""
    from onboard.laser.symmetry import rotational_symmetry, symmetry_warning

    ring = np.full((80, 120), 254)
    ring[10:12, 10:110] = ring[68:70, 10:110] = ring[10:70, 10:12] = ring[10:70, 108:110] = 0
    ring[30:50, 40:42] = ring[30:50, 78:80] = 0  # two pillars, placed symmetrically
    m = _map(tmp_path, "ring.pgm", b"P5 120 80 255\n" + bytes(ring.astype(np.uint8).ravel().tolist()), "")
    assert rotational_symmetry(m)[180] > 0.9 and "turned by 180 deg" in symmetry_warning(m)
    room = ring.copy()
    room[10:40, 60:110] = 254  # cut one corner away: an L
    room[40:42, 60:110] = room[10:42, 60:62] = 0
    m = _map(tmp_path, "l.pgm", b"P5 120 80 255\n" + bytes(room.astype(np.uint8).ravel().tolist()), "")
    assert max(rotational_symmetry(m).values()) < 0.8 and symmetry_warning(m) is None
