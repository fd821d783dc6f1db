"""Opening files whose names come from input (a log header, a config, a telemetry
message, a command line) without hanging or exhausting memory: only regular
files, opened without blocking (a FIFO would wait for a writer forever), and
read with a size cap (/dev/zero, or a 40 GB "map", never fills memory).
Errors are OSError with a one-line reason, as open() raises them.
"""

import errno
import os
import stat

DEFAULT_LIMIT = 64 * 1024 * 1024  # bytes: the largest file any reader of ours takes whole (a 4096^2 PGM is 16 MB)


def open_regular(path, mode="rb"):
    """open(path, mode) for reading, refusing anything but a regular file."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(errno.EISDIR, "is a directory", str(path))
        if not stat.S_ISREG(st.st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        os.set_blocking(fd, True)
        return os.fdopen(fd, mode)
    except BaseException:
        os.close(fd)
        raise


def read_regular(path, limit=DEFAULT_LIMIT, text=False):
    """The bytes (or UTF-8 text) of a regular file of at most `limit` bytes."""
    with open_regular(path) as f:
        size = os.fstat(f.fileno()).st_size
        if size > limit:
            raise OSError(errno.EFBIG, f"{size} bytes, more than the {limit} this reader takes", str(path))
        data = f.read(size + 1)  # (not limit + 1: read(n) allocates n bytes first, a table's limit is 64 MB)
        if len(data) > size:  # grew while read: read on, up to the limit
            data += f.read(limit + 1 - len(data))
    if len(data) > limit:  # grew while read
        raise OSError(errno.EFBIG, f"more than the {limit} bytes this reader takes", str(path))
    return data.decode("utf-8") if text else data
