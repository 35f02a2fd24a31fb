"""Vector BLF (binary logging format), read and written in bulk with numpy.

A BLF file is a 144-byte ``LOGG`` header followed by objects (``LOBJ``); almost all are LOG_CONTAINER objects
holding zlib-compressed (or stored) runs of further objects, which may continue from one container into the
next. Object headers come in two versions (32 or 48 bytes); both carry the object's timestamp in units of
10 us or 1 ns (flags) from the start of measurement. Frames are read from these object types:

| type | name              | read as                                                                  |
|------|-------------------|--------------------------------------------------------------------------|
| 1    | CAN_MESSAGE       | classic frame (remote frames counted)                                    |
| 86   | CAN_MESSAGE2      | classic frame (remote frames counted)                                    |
| 100  | CAN_FD_MESSAGE    | classic frame when the EDL flag is clear, else counted as CAN FD         |
| 101  | CAN_FD_MESSAGE_64 | classic frame when the EDL flag is clear, else counted as CAN FD         |
| 2, 73, 104 | CAN_ERROR, CAN_ERROR_EXT, CAN_FD_ERROR_64 | counted as error frames                  |

Every other object type is counted as another record. The decompressed stream is parsed without a loop over
objects in the common case: all ``LOBJ`` signatures are found at once and the chain of object sizes is checked
against them; only a stream where that check fails (a signature inside data, damage) is walked object by object.

The header's start time is a SYSTEMTIME of the recording PC's local time (python-can writes UTC), so the reader
returns the object timestamps (relative time), puts the start into ``ReadReport.start_time`` and adds it with
``header_utc`` (epoch time). Damaged containers or objects are errors naming their byte offset in the file;
with ``skip_bad`` they are skipped (a damaged container loses its objects) and counted.

The writer writes CAN_MESSAGE objects with 1 ns timestamps in containers of 128 KiB of uncompressed data
(zlib level 6), the header start time being the earliest frame's millisecond (UTC) for epoch frames and zero
(no date) for relative frames, so python-can's BLFReader returns the frames' own timestamps. Resolution: 1 ns
in the file; through float64 epoch seconds about 0.2 us.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fmtvproc.canlog.frames import NO_BUS, FrameArrays
from fmtvproc.canlog.read import ReadContext, timestamps_origin

FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
FILE_HEADER_SIZE = 144
OBJ_BASE = struct.Struct("<4sHHLL")
CONTAINER = struct.Struct("<H6xL4x")

LOG_CONTAINER = 10
CAN_MESSAGE, CAN_MESSAGE2, CAN_FD_MESSAGE, CAN_FD_MESSAGE_64 = 1, 86, 100, 101
ERROR_TYPES = (2, 73, 104)
NO_COMPRESSION, ZLIB_DEFLATE = 0, 2
CAN_MSG_EXT = 0x80000000
REMOTE_FLAG = 0x80
TIME_TEN_MICS = 1

#: uncompressed bytes per container written (as Vector's and python-can's writers)
CONTAINER_BYTES = 128 * 1024
#: decompressed bytes collected before they are parsed
STREAM_BYTES = 8 << 20
#: larger objects are taken as damage
MAX_OBJECT_BYTES = 1 << 24

_HEADER = np.dtype([("sig", "S4"), ("hsize", "<u2"), ("hver", "<u2"), ("osize", "<u4"), ("otype", "<u4"),
                    ("tflags", "<u4"), ("client", "<u2"), ("over", "<u2"), ("ticks", "<u8")])
_CAN = np.dtype([("channel", "<u2"), ("flags", "u1"), ("dlc", "u1"), ("id", "<u4"), ("data", "u1", (8,))])
_CAN_FD = np.dtype([("channel", "<u2"), ("flags", "u1"), ("dlc", "u1"), ("id", "<u4"), ("frame_length", "<u4"),
                    ("bit_count", "u1"), ("fd_flags", "u1"), ("valid", "u1"), ("pad", "u1", (5,)),
                    ("data", "u1", (8,))])
_CAN_FD64 = np.dtype([("channel", "u1"), ("dlc", "u1"), ("valid", "u1"), ("tx_count", "u1"), ("id", "<u4"),
                      ("frame_length", "<u4"), ("flags", "<u4"), ("btr_arb", "<u4"), ("btr_data", "<u4"),
                      ("brs_offset", "<u4"), ("crc_offset", "<u4"), ("bit_count", "<u2"), ("dir", "u1"),
                      ("ext_offset", "u1"), ("crc", "<u4"), ("data", "u1", (8,))])
_MIN_PAYLOAD = {CAN_MESSAGE: 16, CAN_MESSAGE2: 16, CAN_FD_MESSAGE: 24, CAN_FD_MESSAGE_64: 40}


def systemtime_to_datetime(st) -> datetime | None:
    """A SYSTEMTIME tuple (year, month, weekday, day, hour, minute, second, ms) as a naive datetime."""
    try:
        return datetime(st[0], st[1], st[3], st[4], st[5], st[6], st[7] * 1000) if st[0] else None
    except ValueError:
        return None


def _systemtime(t: float) -> tuple[int, ...]:
    if t <= 0:
        return (0,) * 8
    d = datetime.fromtimestamp(round(t, 3), tz=UTC)
    return d.year, d.month, d.isoweekday() % 7, d.day, d.hour, d.minute, d.second, d.microsecond // 1000


def _records(arr: np.ndarray, pos: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Structured records of ``dtype`` starting at byte positions ``pos`` of the byte array ``arr``."""
    if pos.size == 0:
        return np.zeros(0, dtype)
    win = np.lib.stride_tricks.sliding_window_view(arr, dtype.itemsize)
    return np.ascontiguousarray(win[pos]).view(dtype).reshape(-1)


class _Piece:
    """A run of the decompressed object stream, with the file offset of the container each part came from."""

    def __init__(self, rest: bytes = b"", rest_origin: int = 0):
        self.parts: list[bytes] = [rest] if rest else []
        self.size = len(rest)
        self.starts: list[int] = [0] if rest else []
        self.offsets: list[int] = [rest_origin] if rest else []

    def add(self, data: bytes, file_offset: int) -> None:
        self.starts.append(self.size)
        self.offsets.append(file_offset)
        self.parts.append(data)
        self.size += len(data)

    def file_offset(self, piece_offset: int) -> int:
        """Byte offset in the file of the container that holds a position of the piece."""
        if not self.starts:
            return 0
        k = int(np.searchsorted(np.asarray(self.starts), piece_offset, side="right")) - 1
        return self.offsets[max(k, 0)]

    def data(self) -> bytes:
        return b"".join(self.parts)


def _chain(data: bytes, arr: np.ndarray) -> tuple[np.ndarray, int] | None:
    """Object positions of a stream found at once: (positions of complete objects, end of the last one), or
    None when the signatures and sizes do not form one chain (then walk the stream)."""
    n = arr.size
    if n < 16:
        return np.zeros(0, np.int64), 0
    cand = np.flatnonzero((arr[:-3] == 76) & (arr[1:-2] == 79) & (arr[2:-1] == 66) & (arr[3:] == 74))
    cand = cand[cand + 16 <= n]
    if cand.size == 0 or cand[0] != 0:
        return None
    sizes = _records(arr, cand + 8, np.dtype("<u4")).astype(np.int64)
    ends = cand + sizes
    if (sizes < 16).any() or (sizes > MAX_OBJECT_BYTES).any():
        return None
    gaps = cand[1:] - ends[:-1]
    if ((gaps < 0) | (gaps > 4)).any():
        return None
    complete = ends <= n
    k = int(np.count_nonzero(complete))
    if k < cand.size - 1 or (k == cand.size - 1 and complete[-1]):
        return None
    end = int(ends[k - 1]) if k else 0
    return cand[:k], end


def _walk(data: bytes, ctx: ReadContext, piece: _Piece) -> tuple[list[int], int]:
    """Object positions found one by one (python-can's rule: the next 'LOBJ' within 8 bytes of the last end);
    damage is reported and skipped to the next signature. Returns (positions, end of the last whole object)."""
    pos, positions, end = 0, [], 0
    n = len(data)
    while pos + 16 <= n:
        j = data.find(b"LOBJ", pos, pos + 8)
        if j < 0:
            nxt = data.find(b"LOBJ", pos + 1)
            ctx.bad(piece.file_offset(pos), "damaged BLF object (no object signature where one should be)")
            if nxt < 0:
                return positions, n
            pos = end = nxt
            continue
        if j + 16 > n:
            break
        _, hsize, hver, osize, _ = OBJ_BASE.unpack_from(data, j)
        if osize < 16 or osize > MAX_OBJECT_BYTES or hver not in (1, 2) or hsize > osize:
            ctx.bad(piece.file_offset(j), f"damaged BLF object (size {osize}, header version {hver})")
            nxt = data.find(b"LOBJ", j + 4)
            if nxt < 0:
                return positions, n
            pos = end = nxt
            continue
        if j + osize > n:
            break
        positions.append(j)
        pos = end = j + osize
    return positions, end


def _parse_objects(data: bytes, ctx: ReadContext, piece: _Piece, final: bool) -> tuple[FrameArrays, int]:
    """Frames of the complete objects of a piece and where its unparsed rest starts (an object continuing in the
    next container)."""
    arr = np.frombuffer(data, np.uint8)
    found = _chain(data, arr)
    if found is None:
        positions, end = _walk(data, ctx, piece)
        pos = np.asarray(positions, np.int64)
    else:
        pos, end = found
    if final and data[end:].strip(b"\x00"):
        ctx.bad(piece.file_offset(end), "truncated BLF object at the end of the file")
    hdr = _records(arr, pos, _HEADER)
    bad_hdr = (hdr["sig"] != b"LOBJ") | ~np.isin(hdr["hver"], (1, 2)) | (hdr["hsize"] < 32) | \
        (hdr["hsize"].astype(np.int64) > hdr["osize"])
    if bad_hdr.any():
        first = int(pos[np.flatnonzero(bad_hdr)[0]])
        ctx.bad(piece.file_offset(first), "damaged BLF object header", count=int(bad_hdr.sum()))
        pos, hdr = pos[~bad_hdr], hdr[~bad_hdr]
    otype = hdr["otype"]
    payload = pos + hdr["hsize"].astype(np.int64)
    room = hdr["osize"].astype(np.int64) - hdr["hsize"].astype(np.int64)
    kinds = [CAN_MESSAGE, CAN_MESSAGE2, CAN_FD_MESSAGE, CAN_FD_MESSAGE_64]
    is_can = np.isin(otype, kinds)
    need = np.select([otype == k for k in _MIN_PAYLOAD], list(_MIN_PAYLOAD.values()), 0)
    short = is_can & (room < need)
    if short.any():
        ctx.bad(piece.file_offset(int(pos[np.flatnonzero(short)[0]])), "BLF CAN object too short",
                count=int(short.sum()))
        is_can &= ~short
    ctx.count("error", int(np.isin(otype, ERROR_TYPES).sum()))
    ctx.count("other", int((~is_can & ~np.isin(otype, ERROR_TYPES) & ~short).sum()))

    ticks = hdr["ticks"].astype(np.float64)
    factor = np.where(hdr["tflags"] == TIME_TEN_MICS, 1e-5, 1e-9)
    seconds = ticks * factor
    parts = []
    for kind in kinds:
        sel = np.flatnonzero(otype == kind) if is_can.any() else np.zeros(0, np.int64)
        sel = sel[is_can[sel]]
        if sel.size == 0:
            continue
        if kind in (CAN_MESSAGE, CAN_MESSAGE2):
            rec = _records(arr, payload[sel], _CAN)
            remote = (rec["flags"] & REMOTE_FLAG) != 0
            fd = np.zeros(sel.size, bool)
            ctx.count("long_dlc", int(((rec["dlc"] > 8) & ~remote).sum()))
            dlc = np.minimum(rec["dlc"], 8)
        elif kind == CAN_FD_MESSAGE:
            rec = _records(arr, payload[sel], _CAN_FD)
            remote = (rec["flags"] & REMOTE_FLAG) != 0
            fd = (rec["fd_flags"] & 1) != 0
            dlc = np.minimum(np.minimum(rec["dlc"], 8), rec["valid"])
        else:
            rec = _records(arr, payload[sel], _CAN_FD64)
            remote = (rec["flags"] & 0x0010) != 0
            fd = (rec["flags"] & 0x1000) != 0
            dlc = np.minimum(np.minimum(rec["dlc"], 8), rec["valid"])
        ctx.count("remote", int((remote & ~fd).sum()))
        ctx.count("fd", int(fd.sum()))
        keep = ~remote & ~fd
        raw_id = rec["id"][keep]
        data = rec["data"][keep].copy()
        dlc = dlc[keep].astype(np.uint8)
        data[np.arange(8)[None, :] >= dlc[:, None]] = 0
        parts.append((sel[keep], seconds[sel[keep]], raw_id & 0x1FFFFFFF, (raw_id & CAN_MSG_EXT) != 0, dlc, data,
                      rec["channel"][keep].astype(np.int64)))
    if not parts:
        return FrameArrays.empty(), end
    order_idx = np.concatenate([p[0] for p in parts])
    order = np.argsort(order_idx, kind="stable")
    cols = [np.concatenate([p[i] for p in parts])[order] for i in range(1, 7)]
    uniq, code = np.unique(cols[5], return_inverse=True)
    return FrameArrays(cols[0], cols[1].astype(np.uint32), cols[2], cols[3], cols[4], channel=code.astype(np.uint16),
                       buses=tuple(str(int(u)) for u in uniq) or (NO_BUS,)), end


def read_blf(path: Path, ctx: ReadContext, compressed: bool):
    """Frames of a BLF file, in pieces of about STREAM_BYTES of decompressed objects (see the module docstring)."""
    with open(path, "rb") as fh:
        head = fh.read(FILE_HEADER_SIZE)
        if len(head) < FILE_HEADER.size or head[:4] != b"LOGG":
            raise ctx.fail("not a BLF file (no LOGG signature at the start)", hint="check the file and its suffix")
        fields = FILE_HEADER.unpack_from(head)
        start = systemtime_to_datetime(fields[14:22])
        ctx.report.start_time = start
        offset = start.replace(tzinfo=UTC).timestamp() if (ctx.header_utc and start is not None) else 0.0
        file_pos = max(int(fields[1]), FILE_HEADER.size)
        fh.seek(file_pos)
        piece = _Piece()
        for obj_type, base, body in _top_objects(fh, ctx, file_pos):
            if obj_type == LOG_CONTAINER:
                data = _container(body, ctx, base)
                if data is not None:
                    piece.add(data, base)
            else:
                piece.add(body, base)
            if piece.size >= STREAM_BYTES:
                data = piece.data()
                frames, end = _parse_objects(data, ctx, piece, final=False)
                piece = _Piece(data[end:], piece.file_offset(end))
                yield _shift(frames, offset), None
        frames, _ = _parse_objects(piece.data(), ctx, piece, final=True)
        yield _shift(frames, offset), None


def _top_objects(fh, ctx: ReadContext, file_pos: int):
    """(type, file offset, bytes) of the file-level objects; a container's bytes without its base header, any other
    object whole. Damage is reported and, when skipping, the next object signature is searched for."""
    while True:
        base = fh.read(OBJ_BASE.size)
        if len(base) == 0:
            return
        sig, _, _, obj_size, obj_type = OBJ_BASE.unpack(base) if len(base) == OBJ_BASE.size else (b"", 0, 0, 0, 0)
        problem = None
        if len(base) < OBJ_BASE.size:
            problem = "truncated BLF object header at the end of the file"
        elif sig != b"LOBJ" or obj_size < OBJ_BASE.size or obj_size > MAX_OBJECT_BYTES:
            problem = "damaged BLF object (no object signature or a bad size)"
        if problem is None:
            body = fh.read(obj_size - OBJ_BASE.size)
            if len(body) < obj_size - OBJ_BASE.size:
                problem = "truncated BLF object at the end of the file"
        if problem is not None:
            ctx.bad(file_pos, problem)
            nxt = _find_signature(fh, file_pos + 1)
            if nxt is None:
                return
            file_pos = nxt
            fh.seek(file_pos)
            continue
        fh.read(obj_size % 4)
        yield obj_type, file_pos, (body if obj_type == LOG_CONTAINER else base + body)
        file_pos += obj_size + obj_size % 4


def _find_signature(fh, start: int, window: int = 1 << 20) -> int | None:
    pos = start
    while True:
        fh.seek(pos)
        chunk = fh.read(window + 3)
        if len(chunk) < 4:
            return None
        k = chunk.find(b"LOBJ")
        if k >= 0:
            return pos + k
        pos += window


def _shift(frames: FrameArrays, offset: float) -> FrameArrays:
    return replace(frames, timestamp_s=frames.timestamp_s + offset) if offset else frames


def _container(body: bytes, ctx: ReadContext, file_pos: int) -> bytes | None:
    if len(body) < CONTAINER.size:
        ctx.bad(file_pos, "BLF log container too short")
        return None
    method, size = CONTAINER.unpack_from(body)
    payload = body[CONTAINER.size:]
    if method == NO_COMPRESSION:
        data = payload[:size]
    elif method == ZLIB_DEFLATE:
        try:
            z = zlib.decompressobj()
            data = z.decompress(payload, size + 1)
            if not z.eof:
                raise zlib.error("incomplete stream")
        except zlib.error as exc:
            ctx.bad(file_pos, f"damaged compressed BLF log container ({exc})")
            return None
    else:
        ctx.bad(file_pos, f"BLF log container with unknown compression method {method}")
        return None
    if len(data) != size:
        ctx.bad(file_pos, f"BLF log container holds {len(data)} bytes, its header says {size}")
        return None
    return data


def write_blf(fh, frames: FrameArrays) -> None:
    """BLF with CAN_MESSAGE objects, each on its bus's channel (see the module docstring)."""
    origin = timestamps_origin(frames)
    n = len(frames)
    ticks = np.rint((frames.timestamp_s - origin) * 1e9)
    if n and ticks.min() < 0:
        raise ValueError("timestamps before the file's start time")
    obj = np.zeros(n, np.dtype([("hdr", _HEADER), ("can", _CAN)]))
    obj["hdr"]["sig"] = b"LOBJ"
    obj["hdr"]["hsize"] = 32
    obj["hdr"]["hver"] = 1
    obj["hdr"]["osize"] = 48
    obj["hdr"]["otype"] = CAN_MESSAGE
    obj["hdr"]["tflags"] = 2  # 1 ns
    obj["hdr"]["ticks"] = ticks.astype(np.uint64)
    obj["can"]["channel"] = frames.bus_numbers()
    obj["can"]["dlc"] = frames.dlc
    obj["can"]["id"] = frames.can_id.astype(np.uint32) | np.where(frames.extended, CAN_MSG_EXT, 0).astype(np.uint32)
    obj["can"]["data"] = frames.data
    raw = obj.tobytes()
    fh.write(b"\x00" * FILE_HEADER_SIZE)
    uncompressed = FILE_HEADER_SIZE
    size = FILE_HEADER_SIZE
    for k in range(0, len(raw), CONTAINER_BYTES):
        chunk = raw[k:k + CONTAINER_BYTES]
        packed = zlib.compress(chunk, 6)
        obj_size = OBJ_BASE.size + CONTAINER.size + len(packed)
        fh.write(OBJ_BASE.pack(b"LOBJ", OBJ_BASE.size, 1, obj_size, LOG_CONTAINER))
        fh.write(CONTAINER.pack(ZLIB_DEFLATE, len(chunk)))
        fh.write(packed)
        fh.write(b"\x00" * (obj_size % 4))
        size += obj_size + obj_size % 4
        uncompressed += OBJ_BASE.size + CONTAINER.size + len(chunk)
    last = float(frames.timestamp_s.max()) if (n and frames.epoch) else 0.0
    header = FILE_HEADER.pack(b"LOGG", FILE_HEADER_SIZE, 5, 0, 0, 0, 2, 6, 8, 1, size, uncompressed, n, 0,
                              *_systemtime(origin), *_systemtime(last))
    fh.seek(0)
    fh.write(header)
    fh.seek(0, 2)
