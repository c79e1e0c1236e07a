"""TensorBoard scalar logs without the tensorboard package.

Writes the event-file format TensorBoard reads (TFRecord framing around `Event` protobufs with
scalar `Summary` values), so training runs log curves without pulling tensorboard and its
dependencies into the install; `tensorboard --logdir RUN` shows them.
"""

from __future__ import annotations

import socket
import struct
import time
from pathlib import Path


def _crc32c_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def _crc32c(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for b in data:
        crc = _TABLE[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def _masked_crc(data: bytes) -> int:
    crc = _crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(value: int) -> bytes:
    out = bytearray()
    value &= (1 << 64) - 1
    while True:
        bits = value & 0x7F
        value >>= 7
        if value:
            out.append(bits | 0x80)
        else:
            out.append(bits)
            return bytes(out)


def _field_bytes(number: int, payload: bytes) -> bytes:
    return _varint((number << 3) | 2) + _varint(len(payload)) + payload


def _event(wall_time: float, step: int, *, file_version: str | None = None, summary: bytes | None = None):
    msg = _varint((1 << 3) | 1) + struct.pack("<d", wall_time) + _varint(2 << 3) + _varint(step)
    if file_version is not None:
        msg += _field_bytes(3, file_version.encode())
    if summary is not None:
        msg += _field_bytes(5, summary)
    return msg


class ScalarWriter:
    """Append-only TensorBoard event file of scalars, flushed after every write."""

    def __init__(self, log_dir: str | Path) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        name = f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}"
        self.path = self.log_dir / name
        self._file = open(self.path, "ab")  # noqa: SIM115  (kept open for the run)
        self._write(_event(time.time(), 0, file_version="brain.Event:2"))

    def _write(self, record: bytes) -> None:
        header = struct.pack("<Q", len(record))
        self._file.write(header + struct.pack("<I", _masked_crc(header)))
        self._file.write(record + struct.pack("<I", _masked_crc(record)))
        self._file.flush()

    def add_scalars(self, step: int, values: dict[str, float]) -> None:
        """Log `{tag: value}` at `step`."""
        summary = b""
        for tag, value in values.items():
            val = _field_bytes(1, tag.encode()) + _varint((2 << 3) | 5) + struct.pack("<f", float(value))
            summary += _field_bytes(1, val)
        self._write(_event(time.time(), int(step), summary=summary))

    def close(self) -> None:
        self._file.close()


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def _fields(data: bytes):
    """(field number, wire type, value) of a protobuf message; enough for Event and Summary."""
    pos = 0
    while pos < len(data):
        key, pos = _read_varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _read_varint(data, pos)
        elif wire == 1:
            value, pos = data[pos : pos + 8], pos + 8
        elif wire == 5:
            value, pos = data[pos : pos + 4], pos + 4
        elif wire == 2:
            size, pos = _read_varint(data, pos)
            value, pos = data[pos : pos + size], pos + size
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        yield number, wire, value


def read_scalars(path: str | Path) -> dict[str, list[tuple[int, float]]]:
    """`{tag: [(step, value), ...]}` from a TensorBoard event file (scalars only; CRCs checked).

    A last record cut short (a run still writing) ends the reading, as TensorBoard does; a bad
    checksum anywhere raises ValueError naming the file and the byte.
    """
    data = Path(path).read_bytes()
    out: dict[str, list[tuple[int, float]]] = {}
    pos = 0
    while pos + 12 <= len(data):
        header = data[pos : pos + 8]
        (size,) = struct.unpack("<Q", header)
        if struct.unpack("<I", data[pos + 8 : pos + 12])[0] != _masked_crc(header):
            raise ValueError(f"{path}: corrupt event record header at byte {pos}")
        if pos + 16 + size > len(data):
            break
        record = data[pos + 12 : pos + 12 + size]
        if struct.unpack("<I", data[pos + 12 + size : pos + 16 + size])[0] != _masked_crc(record):
            raise ValueError(f"{path}: bad checksum in the event record at byte {pos}")
        pos += 16 + size
        step, summary = 0, None
        for number, _, value in _fields(record):
            if number == 2:
                step = value
            elif number == 5:
                summary = value
        if summary is None:
            continue
        for number, _, value in _fields(summary):
            if number != 1:
                continue
            tag, scalar = None, None
            for n, wire, v in _fields(value):
                if n == 1:
                    tag = v.decode()
                elif n == 2 and wire == 5:
                    (scalar,) = struct.unpack("<f", v)
            if tag is not None and scalar is not None:
                out.setdefault(tag, []).append((int(step), float(scalar)))
    return out
