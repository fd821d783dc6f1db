"""msgpack from outside (a serial link, a socket, a file) with explicit limits.

`unpack(data, max_bytes)` refuses input longer than `max_bytes` before parsing
and caps every string, byte string, array and map at that size, so a hostile
length field cannot make the reader allocate more than the input allows. Any
malformed input raises ValueError (msgpack raises several types; callers
handle one)."""

import msgpack


def unpack(data, max_bytes):
    """The object `data` encodes; ValueError when it is too long or not msgpack."""
    if len(data) > max_bytes:
        raise ValueError(f"{len(data)} bytes, more than the {max_bytes} allowed")
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=False, max_str_len=max_bytes, max_bin_len=max_bytes,
                               max_array_len=max_bytes, max_map_len=max_bytes, max_ext_len=max_bytes)
    except Exception as e:  # ExtraData, FormatError, StackError, ValueError, TypeError...
        raise ValueError(f"not msgpack ({type(e).__name__})") from None
