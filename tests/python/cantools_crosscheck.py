#!/usr/bin/env python3
"""Independent decoder/encoder for the cantools cross-check (tests/cantools_crosscheck.rs).

Uses only the project's DBC and cantools, never the project's code:

  cantools_crosscheck.py decode DBC IN.json OUT.json
      IN:  [{"id": 289, "data": "8561980800000087"}, ...]
      OUT: [{"name": "GYRO_YAW", "signals": {"RateVoltage": 2496.5, ...}}, ...]
  cantools_crosscheck.py encode DBC IN.json OUT.json
      IN:  [{"name": "GYRO_YAW", "signals": {"RateVoltage": 2496.5, ...}}, ...]
           (without Crc; Counter given where the message has one)
      OUT: [{"id": 289, "data": "..."}, ...] with the trailer CRC computed here.
"""
import json
import sys

import cantools


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, not reflected, xorout 0xFF (bitwise)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


assert crc8_sae_j1850(b"123456789") == 0x4B


def decode(db, frames):
    out = []
    for f in frames:
        msg = db.get_message_by_frame_id(f["id"])
        data = bytes.fromhex(f["data"])
        signals = msg.decode(data, decode_choices=False, scaling=True)
        out.append({"name": msg.name, "signals": {k: float(v) for k, v in signals.items()}})
    return out


def encode(db, items):
    out = []
    for item in items:
        msg = db.get_message_by_name(item["name"])
        signals = dict(item["signals"])
        has_crc = any(s.name == "Crc" for s in msg.signals)
        if has_crc:
            signals["Crc"] = 0
        data = bytearray(msg.encode(signals, scaling=True, strict=True))
        if has_crc:
            data[7] = crc8_sae_j1850(bytes(data[:7]))
        out.append({"id": msg.frame_id, "data": data.hex().upper()})
    return out


def main():
    mode, dbc, src, dst = sys.argv[1:5]
    db = cantools.database.load_file(dbc)
    with open(src) as fh:
        items = json.load(fh)
    result = decode(db, items) if mode == "decode" else encode(db, items)
    with open(dst, "w") as fh:
        json.dump(result, fh)


if __name__ == "__main__":
    main()
