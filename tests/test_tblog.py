"""The TensorBoard writer produces valid TFRecord framing and Event protobufs."""

from __future__ import annotations

import struct

import pytest

from fova_warp.tblog import ScalarWriter, _crc32c, _masked_crc, read_scalars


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


def test_read_scalars_reads_back_what_the_writer_wrote(tmp_path):
    w = ScalarWriter(tmp_path)
    w.add_scalars(1, {"train/loss": 2.5, "train/lr": 1e-4})
    w.add_scalars(10, {"train/loss": 0.75})
    w.close()
    got = read_scalars(w.path)
    assert got["train/loss"] == [(1, 2.5), (10, 0.75)]
    assert got["train/lr"][0][0] == 1 and abs(got["train/lr"][0][1] - 1e-4) < 1e-10
    data = w.path.read_bytes()
    cut = tmp_path / "cut.tfevents"
    cut.write_bytes(data[:-5])  # a run still writing its last record
    assert read_scalars(cut)["train/loss"] == [(1, 2.5)]
    bad = bytearray(data)
    bad[-3] ^= 0xFF  # inside the last record's checksum
    (tmp_path / "bad.tfevents").write_bytes(bytes(bad))
    with pytest.raises(ValueError, match="bad.tfevents"):
        read_scalars(tmp_path / "bad.tfevents")
