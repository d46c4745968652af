"""Resynchronising a byte stream on a frame marker, shared by the Dynamixel packet parser
(header FF FF FD) and the tactile-module frame parser (its sync pair)."""


def seek_marker(buf: bytearray, marker: bytes) -> int:
    """Drop the bytes of ``buf`` before the first ``marker``; return how many were dropped.

    Afterwards ``buf`` starts with ``marker``, or, where it holds none, keeps only its longest
    tail that may begin one (a proper prefix of ``marker``) for the next bytes to complete.
    """
    start = buf.find(marker)
    if start < 0:
        keep = next((k for k in range(len(marker) - 1, 0, -1) if buf.endswith(marker[:k])), 0)
        start = len(buf) - keep
    del buf[:start]
    return start
