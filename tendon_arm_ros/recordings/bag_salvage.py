"""Reading an MCAP file whose writer never closed it (the recorder was killed).

Such a file has no summary, no footer and no ``metadata.yaml`` beside it.  ``rosbags``
cannot open it: its ``rosbag2.Reader`` (and ``highlevel.AnyReader``) require
``metadata.yaml``, and its ``McapReader`` checks the footer's magic first ("File end
magic is invalid.") and has no public way to scan a file without one (its scanning
methods need the data bounds that only opening sets, and a record cut off mid-way makes
them raise).  So this module scans the records itself, following the MCAP
specification's record layout, and keeps every complete one up to the truncation.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from .recording import RecordingError


@dataclass
class BagSource:
    """Topics, metadata and a message iterator of a bag, from rosbags or salvaged."""

    topics: dict[str, str]
    metadata: dict[str, str]
    message_count: int
    messages: Callable[[set[str]], Iterator[tuple[str, str, int, bytes]]]
    close: Callable[[], None]
    salvage_note: str = ""


def salvage_mcap(path: Path, why: str) -> BagSource:
    """Scan an MCAP file that was never closed (no summary, footer or metadata.yaml, e.g.
    the recorder was killed): every complete record up to the truncation is used.  Only
    uncompressed chunks (what the recorder writes) are supported."""
    data = path.read_bytes()
    if not data.startswith(b"\x89MCAP0\r\n"):
        raise RecordingError(f"{path}: not a readable rosbag2 bag ({why}) and not an MCAP file")

    def uint(size: int) -> Callable[[bytes, int], int]:
        return lambda b, o: int.from_bytes(b[o:o + size], "little")

    u16, u32, u64 = uint(2), uint(4), uint(8)

    def string(b: bytes, o: int) -> tuple[str, int]:
        n = u32(b, o)
        return b[o + 4:o + 4 + n].decode(), o + 4 + n

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    found: list[tuple[str, str, int, bytes]] = []
    truncated = compressed = 0

    def records(b: bytes, pos: int, top: bool) -> None:
        nonlocal truncated, compressed
        while pos + 9 <= len(b):
            op, length = b[pos], u64(b, pos + 1)
            body = b[pos + 9:pos + 9 + length]
            if len(body) < length:
                truncated += 1
                return
            pos += 9 + length
            if op == 0x03:
                schemas[u16(body, 0)] = string(body, 2)[0]
            elif op == 0x04:
                cid, sid = u16(body, 0), u16(body, 2)
                topic, _ = string(body, 4)
                channels[cid] = (topic, schemas.get(sid, ""))
            elif op == 0x05:
                cid = u16(body, 0)
                if cid in channels:
                    found.append((*channels[cid], u64(body, 6), bytes(body[22:])))
            elif op == 0x06 and top:
                comp, o = string(body, 28)
                if comp:
                    compressed += 1
                    continue
                size = u64(body, o)
                records(body[o + 8:o + 8 + size], 0, False)
            elif op == 0x02:  # footer: the file was closed after all
                return

    records(data, 8, True)
    topics = {t: m for t, m in channels.values()}
    note = (f"{path}: the bag was not closed ({why.strip()}); salvaged {len(found)} messages "
            "by scanning the MCAP file" + (f", {compressed} compressed chunks not read"
                                           if compressed else "")
            + ("; the last record was cut off" if truncated else ""))

    def messages(wanted: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
        return iter(sorted((m for m in found if m[0] in wanted), key=lambda m: m[2]))

    return BagSource(topics=topics, metadata={}, message_count=len(found),
                      messages=messages, close=lambda: None, salvage_note=note)
