"""The binary snapshot frame of the websocket ``/api/stream`` (``format=binary``, and ``format=auto``
above :data:`server.api.STREAM_BINARY_ABOVE` aircraft).

Owns the wire layout below, :class:`BinaryStreamEncoder` (one :class:`~server.snapshot.Snapshot` ->
one binary websocket message, encoded once per snapshot version and shared by every connection),
:func:`decode_frame` / :class:`StreamDecoder` (the reference decoder, for tests and Python clients)
and :func:`detail_summary` (the per-instant figures a ``detail=true`` frame carries in either format,
so the JSON and the binary frames cannot disagree).  Event frames are never binary; the JSON
snapshot frame is :class:`server.api.StreamEncoder`.

Layout of one message (every number little-endian)::

    offset  size  field
    0       4     magic b"NFAT"
    4       2     format version, uint16 (FORMAT_VERSION = 1)
    6       2     flags, uint16 (0; reserved)
    8       4     header length H, uint32 (bytes of the JSON header, padding included)
    12      H     header: a UTF-8 JSON object, padded with spaces so that 12 + H is a multiple of 4
    12 + H  ...   column data ("data start"); every column starts at a multiple of 4 bytes from
                  the data start (zero bytes between columns), so it can be viewed in place
                  (``Float32Array(buffer, 12 + H + offset, length)``)

The header object::

    type "snapshot", format_version 1, version (of the snapshot), step, time (s, 3 decimals),
    running, scenario, n (aircraft = rows),
    columns: [{name, dtype, offset, length}]  offset in bytes from the data start, length in
             elements; dtype a numpy little-endian code: "<f4" float32, "<i2" int16, "|u1" uint8,
             "<u4" uint32
    codes:   {"mode": [names by code], "status": [names by code]}
    callsigns_id:       which callsign list the rows are in (see below)
    callsigns_included: whether this message carries that list
    detail=true only: counts, complete, dt, metrics (as in the JSON detail frame)

Columns, in this order (n elements each unless said otherwise)::

    x, y, heading, speed   <f4   scenario display units (heading in degrees, as the JSON frame)
    priority               <i2   priority class 0..1000
    mode, status           |u1   index into codes.mode / codes.status
    in_los                 |u1   1 = in a loss of separation now
    unable                 |u1   1 = its safety filter found no conflict-free command at the last step
    phi, time_left         <f4   detail=true only; NaN where the JSON frame says null
    callsign_offsets       <u4   n + 1 byte offsets into callsign_blob (name i is
                                 blob[offsets[i]:offsets[i + 1]]); only when callsigns_included
    callsign_blob          |u1   the callsigns' UTF-8 bytes, concatenated; only when callsigns_included

Callsigns are most of the bytes and rarely change, so a connection gets them only when the list
differs from the last one it got.  ``callsigns_id`` names a list by its content: the first 16 hex
digits of the BLAKE2b digest of its offsets and blob columns.  It is the same for the same list in
any frame, connection or run; a client keeps the list of the last frame with
``callsigns_included: true`` and uses it for every frame with the same id.  A frame without the list
whose id is not the client's (which the server never sends) means the client is out of step: it
should reconnect (a new connection's first binary frame always carries the list).

Precision: float32, i.e. about 7 significant digits (x and y to ~2e-4 units in a 2700-unit sector);
the JSON frame rounds x and y to 4 decimals and heading and speed to 1.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from typing import Any

import numpy as np

from .snapshot import MODE_NAME_TABLE, STATUS_NAME_TABLE, Snapshot

MAGIC = b"NFAT"
FORMAT_VERSION = 1
PREFIX = struct.Struct("<4sHHI")      # magic, format version, flags, header length
ALIGN = 4
MODE_CODES: tuple[str, ...] = tuple(str(name) for name in MODE_NAME_TABLE)
STATUS_CODES: tuple[str, ...] = tuple(str(name) for name in STATUS_NAME_TABLE)
DETAIL_METRICS = ("los_controlled", "los_uncontrolled", "min_clearance", "arrivals", "still_flying")
_INT16_MIN, _INT16_MAX = -(2 ** 15), 2 ** 15 - 1


# ---------------------------------------------------------------------------- shared with the JSON frame
def _plain(value: Any) -> Any:
    """A JSON value: numpy scalars as Python, NaN/inf as None, recursively (dicts, lists)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def detail_summary(snapshot: Snapshot) -> dict[str, Any]:
    """What a ``detail=true`` frame adds besides the phi and time_left columns, JSON-safe: the counts,
    whether the run is complete (no aircraft active and flying to a fix), dt and the LoS/arrival
    metrics of the snapshot's instant."""
    mode = snapshot.mode            # == per name, not np.isin: that sorts the object array (slow at 100k)
    flying = (snapshot.status == "active") & ((mode == "normal") | (mode == "emergency"))
    metrics = snapshot.metrics
    return {"counts": snapshot.counts, "complete": not bool(flying.any()), "dt": snapshot.dt,
            "metrics": _plain({key: metrics.get(key) for key in DETAIL_METRICS})}


# ---------------------------------------------------------------------------- encoding
def _codes(names: np.ndarray, table: tuple[str, ...]) -> np.ndarray:
    """Names (object array) -> uint8 index into ``table``: one vectorised comparison per name, in table
    order, until every row has its code (usually one or two: nearly everyone is normal and active)."""
    codes = np.zeros(names.shape[0], dtype=np.uint8)
    left = names.shape[0]
    for code, name in enumerate(table):
        if not left:
            break
        match = names == name
        found = int(np.count_nonzero(match))
        if found:
            codes[match] = code
            left -= found
    if left:
        raise ValueError(f"{left} names not in the code table {list(table)}")
    return codes


def callsign_columns(callsign: np.ndarray) -> tuple[np.ndarray, bytes]:
    """(offsets as n + 1 uint32, blob) of a callsign list; the blob is the names' UTF-8, concatenated.

    Vectorised: the names are joined once with NUL separators, whose byte positions give the offsets
    (UTF-8 has no zero byte but NUL itself); a list with a NUL in a name is counted name by name."""
    names = callsign.tolist()
    n = len(names)
    raw = np.frombuffer("\0".join(names).encode("utf-8", errors="replace"), dtype=np.uint8)
    ends = np.flatnonzero(raw == 0)
    if ends.size == max(n - 1, 0):
        offsets = np.empty(n + 1, dtype=np.int64)
        offsets[0] = 0
        offsets[1:n] = ends - np.arange(n - 1)
        offsets[n] = raw.size - max(n - 1, 0)
        blob = raw[raw != 0].tobytes() if ends.size else raw.tobytes()
    else:
        encoded = [str(name).encode("utf-8", errors="replace") for name in names]
        blob = b"".join(encoded)
        offsets = np.zeros(n + 1, dtype=np.int64)
        offsets[1:] = np.cumsum([len(name) for name in encoded])
    if len(blob) >= 2 ** 32:
        raise ValueError("callsigns do not fit uint32 offsets")
    return offsets.astype("<u4"), blob


class _Columns:
    """Column data being laid out: each column padded to a multiple of ALIGN bytes."""

    def __init__(self, start: int = 0) -> None:
        self.parts: list[bytes] = []
        self.entries: list[dict[str, Any]] = []
        self.size = start

    def add(self, name: str, data: np.ndarray | bytes, dtype: str) -> None:
        raw = data if isinstance(data, bytes) else np.ascontiguousarray(data, dtype=dtype).tobytes()
        itemsize = np.dtype(dtype).itemsize
        self.entries.append({"name": name, "dtype": dtype, "offset": self.size, "length": len(raw) // itemsize})
        pad = -len(raw) % ALIGN
        self.parts.append(raw + b"\0" * pad if pad else raw)
        self.size += len(raw) + pad


class BinaryStreamEncoder:
    """Binary frames of snapshots, encoded once per snapshot version (and per variant: with or without
    the detail columns, with or without the callsigns) and shared by every connection.  The callsign
    columns are computed once per callsign list (the snapshot's callsign array object is shared by
    every snapshot taken while the rows in the world did not change)."""

    def __init__(self) -> None:
        self._version = -1
        self._base: _Columns | None = None
        self._detail: _Columns | None = None
        self._summary: dict[str, Any] | None = None
        self._messages: dict[tuple[bool, bool], bytes] = {}
        self._names_of: np.ndarray | None = None          # kept referenced: compared by identity
        self._names: tuple[str, np.ndarray, bytes] = ("", np.zeros(1, dtype="<u4"), b"")

    def callsigns_id(self, snapshot: Snapshot) -> str:
        """The id of the snapshot's callsign list (16 hex digits of a BLAKE2b digest of its columns)."""
        return self._callsigns(snapshot)[0]

    def encode(self, snapshot: Snapshot, *, detail: bool = False, known_callsigns: str | None = None) \
            -> tuple[bytes, str]:
        """(message, callsigns id) of ``snapshot``.  The message carries the callsign list unless
        ``known_callsigns`` is its id (the id of the last list this connection got)."""
        if snapshot.version != self._version:
            self._version, self._base, self._detail, self._summary, self._messages = \
                snapshot.version, None, None, None, {}
        names_id = self._callsigns(snapshot)[0]
        variant = (detail, names_id != known_callsigns)
        message = self._messages.get(variant)
        if message is None:
            message = self._messages[variant] = self._message(snapshot, *variant)
        return message, names_id

    # ------------------------------------------------------------------ internals
    def _callsigns(self, snapshot: Snapshot) -> tuple[str, np.ndarray, bytes]:
        if snapshot.callsign is not self._names_of:
            offsets, blob = callsign_columns(snapshot.callsign)
            digest = hashlib.blake2b(offsets.tobytes(), digest_size=8)
            digest.update(blob)
            self._names_of, self._names = snapshot.callsign, (digest.hexdigest(), offsets, blob)
        return self._names

    def _columns(self, snapshot: Snapshot, detail: bool) -> _Columns:
        """The columns of every variant (and, with ``detail``, phi and time_left after them)."""
        if self._base is None:
            priority = snapshot.priority
            if priority.size and (int(priority.min()) < _INT16_MIN or int(priority.max()) > _INT16_MAX):
                raise ValueError("priority does not fit the int16 column")
            columns = _Columns()
            columns.add("x", snapshot.position[:, 0], "<f4")
            columns.add("y", snapshot.position[:, 1], "<f4")
            columns.add("heading", snapshot.heading, "<f4")
            columns.add("speed", snapshot.speed, "<f4")
            columns.add("priority", priority, "<i2")
            columns.add("mode", _codes(snapshot.mode, MODE_CODES), "|u1")
            columns.add("status", _codes(snapshot.status, STATUS_CODES), "|u1")
            columns.add("in_los", snapshot.in_los, "|u1")
            columns.add("unable", snapshot.unable, "|u1")
            self._base = columns
        if not detail:
            return self._base
        if self._detail is None:
            columns = _Columns(self._base.size)
            columns.add("phi", snapshot.phi, "<f4")
            columns.add("time_left", snapshot.time_left, "<f4")
            columns.parts[:0], columns.entries[:0] = self._base.parts, self._base.entries
            self._detail = columns
        return self._detail

    def _message(self, snapshot: Snapshot, detail: bool, with_callsigns: bool) -> bytes:
        shared = self._columns(snapshot, detail)
        names_id, offsets, blob = self._callsigns(snapshot)
        entries, parts = shared.entries, shared.parts
        if with_callsigns:
            names = _Columns(shared.size)
            names.add("callsign_offsets", offsets, "<u4")
            names.add("callsign_blob", blob, "|u1")
            entries, parts = entries + names.entries, parts + names.parts
        header: dict[str, Any] = {
            "type": "snapshot", "format_version": FORMAT_VERSION, "version": snapshot.version,
            "step": snapshot.step, "time": round(snapshot.time, 3), "running": snapshot.running,
            "scenario": snapshot.scenario, "n": snapshot.size, "columns": entries,
            "codes": {"mode": list(MODE_CODES), "status": list(STATUS_CODES)},
            "callsigns_id": names_id, "callsigns_included": with_callsigns,
        }
        if detail:
            if self._summary is None:
                self._summary = detail_summary(snapshot)
            header.update(self._summary)
        text = json.dumps(header, allow_nan=False, separators=(",", ":")).encode("utf-8")
        text += b" " * (-(PREFIX.size + len(text)) % ALIGN)
        return b"".join([PREFIX.pack(MAGIC, FORMAT_VERSION, 0, len(text)), text, *parts])


# ---------------------------------------------------------------------------- decoding
def decode_header(data: bytes | bytearray | memoryview) -> tuple[dict[str, Any], int]:
    """(header object, data start) of a binary frame; ValueError if it is not one this module reads."""
    view = memoryview(data)
    if len(view) < PREFIX.size:
        raise ValueError(f"not a binary stream frame: {len(view)} bytes is shorter than the {PREFIX.size}-byte prefix")
    magic, version, _flags, length = PREFIX.unpack_from(view)
    if magic != MAGIC:
        raise ValueError(f"not a binary stream frame: magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != FORMAT_VERSION:
        raise ValueError(f"binary stream frame format {version}; this decoder reads format {FORMAT_VERSION}")
    start = PREFIX.size + length
    if start > len(view):
        raise ValueError("truncated binary stream frame: the header runs past the end")
    return json.loads(bytes(view[PREFIX.size:start]).decode("utf-8")), start


def decode_frame(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """One binary frame as the JSON frame's keys with numpy values, plus the header's own keys.

    ``x``, ``y``, ``heading``, ``speed`` (and ``phi``, ``time_left``) float32; ``priority`` int16;
    ``mode``, ``status`` arrays of names (``mode_code`` / ``status_code``: the uint8 codes);
    ``in_los`` and ``unable`` bool (``unable`` all False in a frame without that column);
    ``callsign`` an array of str when the frame carries the list, else None (use
    :class:`StreamDecoder` to fill it in from an earlier frame of the same connection).  The arrays
    are read-only views into ``data``."""
    header, start = decode_header(data)
    view = memoryview(data)
    frame: dict[str, Any] = dict(header)
    arrays: dict[str, np.ndarray] = {}
    for column in header["columns"]:
        dtype = np.dtype(column["dtype"])
        begin = start + int(column["offset"])
        end = begin + int(column["length"]) * dtype.itemsize
        if end > len(view):
            raise ValueError(f"truncated binary stream frame: column {column['name']} runs past the end")
        arrays[column["name"]] = np.frombuffer(view[begin:end], dtype=dtype)
    n = int(header["n"])
    for name in ("x", "y", "heading", "speed", "priority", "mode", "status", "in_los"):
        if name not in arrays or arrays[name].shape[0] != n:
            raise ValueError(f"binary stream frame without a {n}-element {name} column")
    for name in ("x", "y", "heading", "speed", "priority", "phi", "time_left"):
        if name in arrays:
            frame[name] = arrays[name]
    for name, table in (("mode", header["codes"]["mode"]), ("status", header["codes"]["status"])):
        frame[f"{name}_code"] = arrays[name]
        frame[name] = np.asarray(table, dtype=object)[arrays[name]]
    frame["in_los"] = arrays["in_los"].astype(bool)
    frame["unable"] = arrays["unable"].astype(bool) if "unable" in arrays else np.zeros(n, dtype=bool)
    frame["callsign"] = None
    if header.get("callsigns_included"):
        offsets = arrays["callsign_offsets"].astype(np.int64)
        blob = arrays["callsign_blob"].tobytes()
        if offsets.shape[0] != n + 1 or int(offsets[-1]) != len(blob):
            raise ValueError("binary stream frame whose callsign offsets do not match its blob")
        text = blob.decode("utf-8")
        if len(text) == len(blob):                 # ASCII: byte offsets are character offsets
            bounds = offsets.tolist()
            names = [text[bounds[i]:bounds[i + 1]] for i in range(n)]
        else:
            names = [blob[offsets[i]:offsets[i + 1]].decode("utf-8") for i in range(n)]
        frame["callsign"] = np.array(names, dtype=object)
    return frame


class StreamDecoder:
    """Decodes the binary frames of one connection, filling in ``callsign`` from the last frame that
    carried the list (a client of ``/api/stream?format=binary`` keeps one of these per connection)."""

    def __init__(self) -> None:
        self.callsigns_id: str | None = None
        self.callsign: np.ndarray | None = None

    def decode(self, data: bytes | bytearray | memoryview) -> dict[str, Any]:
        frame = decode_frame(data)
        if frame["callsign"] is not None:
            self.callsigns_id, self.callsign = frame["callsigns_id"], frame["callsign"]
        elif frame["callsigns_id"] != self.callsigns_id:
            raise ValueError(f"frame refers to callsign list {frame['callsigns_id']}, this connection has "
                             f"{self.callsigns_id}: reconnect")
        else:
            frame["callsign"] = self.callsign
        return frame
