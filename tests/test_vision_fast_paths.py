"""The vision shortcuts equal their plain reference implementations, exactly
(integers and class images) or to 1e-12 (centroids): pixel words against
per-channel lookups, both table kinds, the run finder against a per-row scan,
and the run-by-run blob merge against the vectorized one and a flood fill."""

import numpy as np
from hypothesis import given, settings, strategies as st

from hal.sim.render import sim_colour_table
from onboard.vision.blobs import blobs, runs
from onboard.vision.colour_table import LookupTable, PixelWords

THRESHOLDS = sim_colour_table()
LOOKUP = LookupTable(["a", "b", "c"], np.random.default_rng(7).integers(0, 4, 1 << 18, dtype=np.uint8), 6)
LOOKUP7 = LookupTable(["a", "b"], np.random.default_rng(8).integers(0, 3, 1 << 21, dtype=np.uint8), 7)


def thresholds_reference(frame):
    y, cb, cr = THRESHOLDS.luts
    return THRESHOLDS._first[y[frame[..., 0]] & cb[frame[..., 1]] & cr[frame[..., 2]]]


def lookup_reference(table, frame):
    s = 8 - table.bits
    return table.lut[frame[..., 0] >> s, frame[..., 1] >> s, frame[..., 2] >> s]


def slices(n):
    bound = st.one_of(st.none(), st.integers(-n - 1, n + 1))
    return st.builds(slice, bound, bound, st.integers(1, 3))


@st.composite
def frames_and_regions(draw):
    h, w = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    frame = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    return frame, draw(slices(h)), draw(slices(w))


@settings(max_examples=300, deadline=None)
@given(frames_and_regions())
def test_pixel_words_segment_like_per_channel_lookups(case):
    frame, rows, cols = case
    words = PixelWords(frame)[rows, cols]
    part = frame[rows, cols]
    np.testing.assert_array_equal(THRESHOLDS.segment_words(words), thresholds_reference(part))
    for table in (LOOKUP, LOOKUP7):
        np.testing.assert_array_equal(table.segment_words(words), lookup_reference(table, part))


def test_a_camera_frame_and_its_read_only_buffer():
    frame = np.random.default_rng(3).integers(0, 256, (160, 208, 3), dtype=np.uint8)
    from_bytes = np.frombuffer(frame.tobytes(), np.uint8).reshape(frame.shape)  # as a log record gives it
    for f in (frame, from_bytes, frame[::-1], frame[:, ::2]):  # views that are not contiguous get copied
        np.testing.assert_array_equal(THRESHOLDS.segment(f), thresholds_reference(f))
        np.testing.assert_array_equal(LOOKUP.segment(f), lookup_reference(LOOKUP, f))
    compiled = THRESHOLDS.to_lookup(6)
    assert np.mean(compiled.segment(frame) == THRESHOLDS.segment(frame)) > 0.97  # box edges move to cell edges


def runs_reference(classes, wanted):
    out = []
    for c in sorted(set(wanted)):
        for r, line in enumerate(classes):
            u = 0
            while u < line.size:
                e = u
                while e < line.size and line[e] == line[u]:
                    e += 1
                if line[u] == c:
                    out.append((c, r, u, e))
                u = e
    return out


def flood_fill_blobs(classes, wanted, min_pixels):
    h, w = classes.shape
    seen = np.zeros((h, w), bool)
    found = []
    for v in range(h):
        for u in range(w):
            c = classes[v, u]
            if seen[v, u] or c not in wanted:
                continue
            stack, pixels = [(v, u)], []
            seen[v, u] = True
            while stack:
                y, x = stack.pop()
                pixels.append((y, x))
                for y2, x2 in ((y + 1, x), (y - 1, x), (y, x + 1), (y, x - 1)):
                    if 0 <= y2 < h and 0 <= x2 < w and not seen[y2, x2] and classes[y2, x2] == c:
                        seen[y2, x2] = True
                        stack.append((y2, x2))
            if len(pixels) >= min_pixels:
                ys, xs = np.array(pixels).T
                found.append((int(c), xs.min(), xs.max() + 1, ys.min(), ys.max() + 1, len(pixels),
                              xs.mean() + 0.5, ys.mean() + 0.5))
    return sorted(found)


@st.composite
def class_images(draw):
    h, w = draw(st.integers(1, 24)), draw(st.integers(1, 24))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    density = draw(st.floats(0.05, 0.95))
    img = ((rng.random((h, w)) < density) * rng.integers(1, draw(st.integers(1, 4)) + 1, (h, w))).astype(np.uint8)
    return img, sorted(set(draw(st.lists(st.integers(0, 4), min_size=1, max_size=3))))


@settings(max_examples=300, deadline=None)
@given(class_images(), st.integers(1, 4))
def test_runs_and_both_blob_merges_equal_the_plain_ones(case, min_pixels):
    img, wanted = case
    assert list(zip(*[a.tolist() for a in runs(img, wanted)])) == runs_reference(img, wanted)
    sequential = blobs(img, wanted, min_pixels, sequential_runs=10**9)
    vectorized = blobs(img, wanted, min_pixels, sequential_runs=-1)
    assert [b[:6] for b in sequential] == [b[:6] for b in vectorized]
    np.testing.assert_allclose([b[6:] for b in sequential], [b[6:] for b in vectorized], rtol=0, atol=1e-12)
    reference = flood_fill_blobs(img, wanted, min_pixels)
    assert sorted(b[:6] for b in sequential) == [r[:6] for r in reference]
    got = sorted(sequential)
    np.testing.assert_allclose([b[6:] for b in got], [r[6:] for r in reference], rtol=0, atol=1e-9)
    assert [b.pixels for b in sequential] == sorted((b.pixels for b in sequential), reverse=True)
