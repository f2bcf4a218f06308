"""Checkpoints of a running simulation as bytes, and back, exactly.

Owns the checkpoint format: ``MAGIC + version (uint16) + zlib(pickle(state))``, where ``state`` is
:meth:`nav_core.engine.Simulation.checkpoint` less the caches derived from other fields (the
directed and eligible candidate lists, the last step's threat pairs), which the first step after a
decode rebuilds from the same inputs.  The neighbour cache itself is *kept*: it is only candidate
arrays and the positions they were built at, and rebuilding it at another instant changes the order
of the candidate pairs and with it the rounding of the field's products, so a decoded simulation
would drift from the original in the last bits.  Kept, a decoded simulation stepped N times gives
world arrays bit-identical to the original stepped N times.

Decoding never runs code chosen by the bytes: the unpickler resolves only an allow-list of globals
(numpy's array and dtype reconstructors, a few builtin containers, and classes of ``nav_core``
that are dataclasses or enums), so a tampered database can at worst fail to decode.

Capture and encoding are split so a recorder can take the copy under the simulation's lock
(:func:`capture_state`, a few copies of arrays) and pickle and compress on another thread
(:func:`encode_state`).
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import io
import pickle
import struct
import zlib
from typing import Any

from nav_core.engine import Simulation
from nav_core.neighbours import NeighbourCache
from nav_core.state import World, fill_missing_fields

MAGIC = b"NFATC-CK"
FORMAT_VERSION = 1
_HEADER = struct.Struct(">8sH")
COMPRESSION_LEVEL = 1          # zlib: ~3x faster than the default level, most of its gain on these arrays

# Fields rebuilt from the others by the first step (Simulation._eligible_candidates, step()).
DERIVED_FIELDS = ("_directed", "_directed_source", "_eligible", "_eligible_key", "_last_resort",
                  "last_threat_pairs")

_NUMPY_GLOBALS = frozenset({
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"), ("numpy.core.numeric", "_frombuffer"),
})
_BUILTIN_GLOBALS = frozenset({
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "list"), ("builtins", "dict"),
    ("builtins", "tuple"), ("builtins", "complex"), ("builtins", "bytearray"),
    ("collections", "OrderedDict"), ("collections", "deque"),
})


class CheckpointError(ValueError):
    """The bytes are not a checkpoint this version can decode (wrong magic, version, content)."""


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves only the allow-listed globals; anything else is refused before it is imported."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _NUMPY_GLOBALS or (module, name) in _BUILTIN_GLOBALS:
            return super().find_class(module, name)
        if module == "nav_core" or module.startswith("nav_core."):
            found = getattr(importlib.import_module(module), name, None)
            if isinstance(found, type) and found.__module__ == module and \
                    (dataclasses.is_dataclass(found) or issubclass(found, enum.Enum)):
                return found
        raise CheckpointError(f"checkpoint refers to {module}.{name}, which is not allowed in a checkpoint")


def capture_state(sim: Simulation) -> dict[str, Any]:
    """Copies of the simulation's fields, independent of it from now on (take it under the lock
    that serialises steps; a few array copies).  The derived caches are left out."""
    state = sim.checkpoint()
    for name in DERIVED_FIELDS:
        state.pop(name, None)
    cache = state.get("cache")
    if isinstance(cache, NeighbourCache):
        # checkpoint() shares the live cache object: take one of our own.  Its arrays are shared: the
        # cache replaces them on a rebuild and never writes into them (they are read-only), so the
        # encoder may pickle them later (copying them cost 35 ms at 100k aircraft, under the lock)
        state["cache"] = dataclasses.replace(cache)
    state["events"] = [dict(event) for event in state.get("events", [])]
    return state


def encode_state(state: dict[str, Any]) -> bytes:
    """A captured state as checkpoint bytes (pickle protocol 5, zlib)."""
    payload = pickle.dumps(state, protocol=5)
    return _HEADER.pack(MAGIC, FORMAT_VERSION) + zlib.compress(payload, COMPRESSION_LEVEL)


def encode_simulation(sim: Simulation) -> bytes:
    return encode_state(capture_state(sim))


def decode_state(blob: bytes) -> dict[str, Any]:
    """The field dict of checkpoint bytes (CheckpointError if they are not a valid checkpoint)."""
    if len(blob) < _HEADER.size:
        raise CheckpointError("checkpoint too short")
    magic, version = _HEADER.unpack_from(blob)
    if magic != MAGIC:
        raise CheckpointError("not an NF-ATC checkpoint")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint format {version}, this version reads format {FORMAT_VERSION}")
    try:
        payload = zlib.decompress(blob[_HEADER.size:])
        state = _RestrictedUnpickler(io.BytesIO(payload)).load()
    except CheckpointError:
        raise
    except Exception as error:   # zlib.error, UnpicklingError, EOFError, a constructor rejecting its values
        raise CheckpointError(f"checkpoint cannot be decoded: {error}") from None
    if not isinstance(state, dict):
        raise CheckpointError("checkpoint does not hold a field dict")
    return state


def decode_simulation(blob: bytes) -> Simulation:
    """A Simulation equal to the one encoded, ready to step (derived caches rebuilt on the first step)."""
    state = decode_state(blob)
    known = {f.name for f in dataclasses.fields(Simulation)}
    unknown = sorted(set(state) - known)
    if unknown:
        raise CheckpointError(f"checkpoint has fields this version does not know: {', '.join(unknown)}")
    if "world" not in state or "config" not in state:
        raise CheckpointError("checkpoint lacks the world or the config")
    if not isinstance(state["world"], World):
        raise CheckpointError("checkpoint's world is not a World")
    try:        # written before a per-aircraft field existed: it starts at a new row's value
        fill_missing_fields(state["world"])
    except ValueError as error:
        raise CheckpointError(f"checkpoint cannot be resumed: {error}") from None
    sim = Simulation(world=state["world"], config=state["config"], cache=state.get("cache"))
    for name, value in state.items():
        setattr(sim, name, value)
    return sim
