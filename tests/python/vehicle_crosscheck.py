#!/usr/bin/env python3
"""Independent decode of a car's frames for tests/vehicle_rav4.rs and tests/vehicle_dbc.rs.

Uses only cantools (loaded non-strictly, as published DBCs need), never the project's code:

  vehicle_crosscheck.py log DBC LOG IFACE OUT.json
      every frame of interface IFACE in the candump log LOG whose id is a message of DBC,
      decoded with all its signals (raw * scale + offset, no value names):
      OUT: {"frames": [[line, id, {"SIGNAL": "value", ...}], ...], "skipped": N}
      (values as Python's repr of the double: exact when read back)
      (line: 1-based line of the log; id: the frame id, bit 31 set for 29-bit ids)
  vehicle_crosscheck.py frames DBC IN.json OUT.json
      IN:  [[id, "hex payload"], ...]   OUT: [{"SIGNAL": "value", ...} or null, ...]
      (null: cantools could not decode the frame)
"""
import json
import sys

import cantools


def load(path):
    return cantools.database.load_file(path, database_format="dbc", strict=False)


def by_id(db):
    out = {}
    for m in db.messages:
        key = m.frame_id | (0x80000000 if m.is_extended_frame else 0)
        out[key] = m
    return out


def decode(msg, data):
    """Every signal's value as the shortest decimal that reads back to the same double
    (repr): JSON number parsers need not round correctly, Rust's str::parse does."""
    signals = msg.decode(data, decode_choices=False, scaling=True, allow_truncated=True)
    return {k: repr(float(v)) for k, v in signals.items()}


def log_mode(dbc, log, iface, out_path):
    db = load(dbc)
    msgs = by_id(db)
    frames = []
    skipped = 0
    with open(log, encoding="ascii", errors="replace") as f:
        for n, line in enumerate(f, start=1):
            parts = line.split()
            if len(parts) < 3 or not parts[0].startswith("(") or parts[1] != iface:
                continue
            ident, _, payload = parts[2].partition("#")
            frame_id = int(ident, 16) | (0x80000000 if len(ident) == 8 else 0)
            msg = msgs.get(frame_id)
            if msg is None:
                skipped += 1
                continue
            data = bytes.fromhex(payload)
            frames.append([n, frame_id, decode(msg, data)])
    with open(out_path, "w") as f:
        json.dump({"frames": frames, "skipped": skipped}, f)


def frames_mode(dbc, in_path, out_path):
    db = load(dbc)
    msgs = by_id(db)
    with open(in_path) as f:
        items = json.load(f)
    out = []
    for frame_id, payload in items:
        msg = msgs.get(frame_id)
        try:
            out.append(decode(msg, bytes.fromhex(payload)) if msg else None)
        except Exception:  # noqa: BLE001 - an undecodable frame is reported as null
            out.append(None)
    with open(out_path, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    if sys.argv[1] == "log":
        log_mode(*sys.argv[2:6])
    elif sys.argv[1] == "frames":
        frames_mode(*sys.argv[2:5])
    else:
        sys.exit(f"unknown mode {sys.argv[1]}")
