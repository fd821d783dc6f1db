"""Learning a colour table (onboard.vision.colour_table) from labelled pixels or
frames, and importing a rUNSWift `.cal` table.

A labelled frame is a YCbCr frame and a label image of the same size (an
index per pixel into a list of names; a name that is not a colour class,
such as `hall`, and unlabelled pixels train nothing); its interior pixels
(whose 3x3 neighbourhood carries the same label: edges are blurred mixtures)
are the samples. Labelled pixels may also come as they are (`learn_lookup`).

`learn_lookup` makes a 3-D lookup table: in each quantized (Y, Cb, Cr) cell a
sample fell in, the class most samples there have; elsewhere a class-balanced
smoothed vote (each class's samples, divided by its count so that a rare class
is not swallowed by a common neighbour, blurred by a Gaussian of `sigma`
cells), and `unknown` where no sample is near (beyond the Gaussian's reach).
Pixels labelled as no colour train a background that competes as a class. `learn_table` makes the threshold boxes (one per class:
the 0.5th to 99.5th percentile of each channel, widened by `margin`).
`confusion` scores a table on other labelled frames.
"""

import numpy as np

from onboard.vision.colour_table import ColourTable, LookupTable

NOT_COLOURS = ("hall", "unknown", "")  # label names that are not colour classes


class ColourSamplesError(ValueError):
    pass


def interior(labels):
    """(H, W) bool: pixels whose 3x3 neighbourhood has their own label."""
    p = np.pad(labels, 1, mode="edge")
    same = np.ones(labels.shape, bool)
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            same &= p[dv:dv + labels.shape[0], du:du + labels.shape[1]] == labels
    return same


def pixels_by_class(samples, names):
    """{name: (K, 3) YCbCr values} of the interior pixels of each colour class."""
    out = {}
    for frame, labels in samples:
        if frame.shape[:2] != labels.shape:
            raise ColourSamplesError(f"label image {labels.shape} does not match frame {frame.shape[:2]}")
        inner = interior(labels)
        for k, name in enumerate(names):
            if name in NOT_COLOURS:
                continue
            m = inner & (labels == k)
            if m.any():
                out.setdefault(name, []).append(frame[m])
    return {k: np.concatenate(v) for k, v in out.items()}


def learn_table(samples, names, margin=8, min_pixels=50):
    """A ColourTable from labelled frames [(frame, labels)] with label `names`."""
    px = pixels_by_class(samples, names)
    px = {k: v for k, v in px.items() if len(v) >= min_pixels}
    if not px:
        raise ColourSamplesError(f"no colour class has {min_pixels} labelled interior pixels")
    ranges = {}
    for name in sorted(px, key=lambda k: len(px[k])):  # rare, specific classes first
        lo = np.percentile(px[name], 0.5, axis=0) - margin
        hi = np.percentile(px[name], 99.5, axis=0) + margin
        ranges[name] = tuple((int(max(a, 0)), int(min(b, 255))) for a, b in zip(lo, hi))
    return ColourTable.from_ranges(ranges)


def confusion(table, samples, names):
    """Interior-pixel confusion: {true name: {predicted class name: count}}."""
    out = {}
    for frame, labels in samples:
        got = table.segment(frame)
        inner = interior(labels)
        for k, name in enumerate(names):
            m = inner & (labels == k)
            if not m.any():
                continue
            counts = np.bincount(got[m], minlength=len(table.classes))
            row = out.setdefault(name, {})
            for c, n in zip(table.classes, counts):
                if n:
                    row[c] = row.get(c, 0) + int(n)
    return out


def learn_lookup(pixels, labels, names, bits=7, sigma=1.5):
    """A LookupTable from pixels (N, 3) uint8 YCbCr labelled `labels` (N,) indices into
    `names`. Pixels labelled with a name that is not a colour (`unknown`, `hall`) train
    the background, which competes like a class and ends as `unknown`; cells beyond
    the Gaussian's reach (4 sigma) of every sample stay unknown."""
    try:
        from scipy import ndimage
    except ImportError:
        raise ColourSamplesError("learning a lookup table needs scipy: pip install -e '.[tools]'") from None
    pixels, labels = np.asarray(pixels, np.uint8).reshape(-1, 3), np.asarray(labels).reshape(-1)
    classes = [n for n in dict.fromkeys(names) if n not in NOT_COLOURS and (labels == names.index(n)).any()]
    if not classes:
        raise ColourSamplesError("no labelled pixel of any colour class")
    groups = [(k, np.isin(labels, [names.index(c) for c in (classes[k - 1],)])) for k in range(1, len(classes) + 1)]
    background = np.isin(labels, [i for i, n in enumerate(names) if n in NOT_COLOURS])
    if background.any():
        groups.append((0, background))
    n = 1 << bits
    q = (pixels >> (8 - bits)).astype(np.intp)
    flat = (q[:, 0] << (2 * bits)) | (q[:, 1] << bits) | q[:, 2]
    best_count = np.zeros(n ** 3, np.float32)
    memory = np.zeros(n ** 3, np.uint8)
    best_vote = np.zeros((n, n, n), np.float32)
    vote_class = np.zeros((n, n, n), np.uint8)
    for k, mine in groups:
        counts = np.bincount(flat[mine], minlength=n ** 3).astype(np.float32)
        more = counts > best_count  # the cell's majority (ties: the class listed first)
        best_count[more], memory[more] = counts[more], k
        vote = ndimage.gaussian_filter(counts.reshape(n, n, n) / mine.sum(), sigma, mode="constant")
        better = vote > best_vote
        best_vote[better], vote_class[better] = vote[better], k
    lut = np.where(best_count.reshape(n, n, n) > 0, memory.reshape(n, n, n), vote_class)
    return LookupTable(classes, lut.astype(np.uint8), bits)


def frame_pixels(samples, names):
    """(pixels (N, 3), labels (N,)) of the interior pixels of labelled frames."""
    px, lab = [], []
    for frame, labels in samples:
        if frame.shape[:2] != labels.shape:
            raise ColourSamplesError(f"label image {labels.shape} does not match frame {frame.shape[:2]}")
        inner = interior(labels)
        px.append(frame[inner])
        lab.append(labels[inner])
    return np.concatenate(px), np.concatenate(lab)


# rUNSWift 2005's colour classes (base/colour/classify/ColourNumbers.txt; 9 and 10 are white and black)
RUNSWIFT_CLASSES = ("orange", "blue", "beacon-green", "yellow", "pink", "blue-dog", "red-dog", "field-green",
                    "unassigned", "white", "black")
RUNSWIFT_FLAG = 0x10  # a flag bit in each byte, masked off
RUNSWIFT_UNCLASSIFIED = 127
RUNSWIFT_BYTES = 128 ** 3
DEFAULT_RUNSWIFT_MAP = {"orange": "orange", "blue": "blue", "beacon-green": "beacon-green", "yellow": "yellow",
                        "pink": "pink", "blue-dog": "blue-dog", "red-dog": "red-dog", "field-green": "green",
                        "white": "white", "black": "black"}  # every class kept; `unassigned` is unknown


def parse_runswift_map(text):
    """'THEIRS=OURS,...' (THEIRS a rUNSWift class name or number) -> {rUNSWift name: our name}."""
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        theirs, sep, ours = part.partition("=")
        theirs, ours = theirs.strip(), ours.strip()
        if theirs.isdigit() and int(theirs) < len(RUNSWIFT_CLASSES):
            theirs = RUNSWIFT_CLASSES[int(theirs)]
        if not sep or theirs not in RUNSWIFT_CLASSES or not ours or ours in NOT_COLOURS:
            raise ColourSamplesError(f"--map: '{part}' is not THEIRS=OURS with THEIRS one of "
                                     f"{', '.join(RUNSWIFT_CLASSES)} (or 0..{len(RUNSWIFT_CLASSES) - 1})")
        out[theirs] = ours
    if not out:
        raise ColourSamplesError("--map names no class")
    return out


def load_runswift(path, map_text=None):
    """import_runswift of a `.cal` file, its classes renamed by a --map text ('THEIRS=OURS,...')."""
    from onboard.safe_files import read_regular

    try:
        raw = read_regular(path, RUNSWIFT_BYTES + 1)
    except OSError as e:
        raise ColourSamplesError(f"{path}: cannot read: {e.strerror or e}") from None
    return import_runswift(raw, parse_runswift_map(map_text) if map_text else None, where=str(path))


def import_runswift(raw: bytes, mapping=None, where="rUNSWift table"):
    """A 128^3 LookupTable from a rUNSWift `.cal` file's bytes: indexed [Y/2][U/2][V/2]
    with U = Cr and V = Cb, one class byte each (the flag bit masked, 127 unclassified),
    the classes renamed by `mapping` {rUNSWift name: ours} (unmapped ones: unknown)."""
    if len(raw) != RUNSWIFT_BYTES:
        raise ColourSamplesError(f"{where}: {len(raw)} bytes, a rUNSWift .cal table has {RUNSWIFT_BYTES} (128^3)")
    mapping = dict(DEFAULT_RUNSWIFT_MAP if mapping is None else mapping)
    cal = np.frombuffer(raw, np.uint8).reshape(128, 128, 128)
    codes = np.where(cal == RUNSWIFT_UNCLASSIFIED, 255, cal & ~np.uint8(RUNSWIFT_FLAG) & 0xFF)
    ours = list(dict.fromkeys(mapping.values()))
    recode = np.zeros(256, np.uint8)  # rUNSWift code -> our class index (0 unknown)
    for code, name in enumerate(RUNSWIFT_CLASSES):
        if name in mapping:
            recode[code] = ours.index(mapping[name]) + 1
    lut = recode[codes].transpose(0, 2, 1)  # [Y][Cr][Cb] -> [Y][Cb][Cr]
    return LookupTable(ours, np.ascontiguousarray(lut), bits=7)
