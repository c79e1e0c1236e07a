"""The TensorBoard writer produces valid TFRecord framing and Event protobufs."""

from __future__ import annotations

import struct

from fova_warp.tblog import ScalarWriter, _crc32c, _masked_crc


def _records(path):
    data = path.read_bytes()
    pos = 0
    while pos < len(data):
        header = data[pos : pos + 8]
        (length,) = struct.unpack("<Q", header)
        (hcrc,) = struct.unpack("<I", data[pos + 8 : pos + 12])
        assert hcrc == _masked_crc(header)
        body = data[pos + 12 : pos + 12 + length]
        (bcrc,) = struct.unpack("<I", data[pos + 12 + length : pos + 16 + length])
        assert bcrc == _masked_crc(body)
        yield body
        pos += 16 + length


def test_crc32c_matches_the_standard_check_value():
    assert _crc32c(b"123456789") == 0xE3069283


def test_scalar_events_are_framed_and_carry_tags_and_values(tmp_path):
    w = ScalarWriter(tmp_path)
    w.add_scalars(7, {"train/loss": 0.5})
    w.close()
    records = list(_records(w.path))
    assert len(records) == 2
    assert b"brain.Event:2" in records[0]
    assert b"train/loss" in records[1] and struct.pack("<f", 0.5) in records[1]
    assert b"\x10\x07" in records[1]  # field 2 (step) = 7
