#!/usr/bin/env python3
"""Writes the hand-made seed inputs of fuzz/corpus/ (run from anywhere).

The seeds are frames and values from docs/exo-h3.md's table and its
edges, in each target's input format (see the targets' doc comments), so a
fuzzing run starts from the protocol instead of from empty input. Inputs the
fuzzer found and `scripts/fuzz.sh --merge` kept sit beside them.
"""
import math
import pathlib
import struct

HERE = pathlib.Path(__file__).resolve().parent


def rec(fid, payload, dlc=None):
    """One decode_frame record: id u16 LE, dlc, 8 data bytes."""
    payload = bytes(payload)
    if dlc is None:
        dlc = len(payload)
    return struct.pack("<HB", fid, dlc) + payload.ljust(8, b"\0")[:8]


def i16s(*v):
    return struct.pack("<3h", *v)


def f64s(*v):
    return struct.pack(f"<{len(v)}d", *v)


def write(target, name, data):
    d = HERE / "corpus" / target
    d.mkdir(parents=True, exist_ok=True)
    (d / f"seed-{name}").write_bytes(data)


# ---- decode_frame ----------------------------------------------------------

telemetry_set = b"".join(
    [
        rec(50, i16s(900, -300, 123)),  # angles 90°, −30°, 12.3°
        rec(51, i16s(450, 1050, -1)),
        rec(52, i16s(1800, 0, 0)),  # 180 °/s
        rec(53, i16s(0, 0, -32768)),
        rec(54, i16s(10, -20, 30)),  # 1, −2, 3 Nm
        rec(55, i16s(1, 0, 0)),
        rec(56, i16s(0, 0, 0)),
        rec(57, i16s(0, 0, 32767)),
        rec(58, [9, 8, 7, 6, 244, 0]),  # feet, 24.4 V
        rec(59, [0, 0, 0, 5, 30, 99]),
    ]
)
write("decode_frame", "telemetry-set", telemetry_set)

startup = b"".join(
    [
        rec(85, [3, 0]),  # high resolution, trigger low
        rec(71, [6] * 6),  # open loop everywhere
        rec(83, i16s(1800, -3600, 450)),  # 50 %, −100 %, 12.5 %
        rec(84, i16s(3600, 0, -18)),
        rec(72, [10, 0xF5, 0x7F, 0x80, 0, 1]),
        rec(73, [0xFF, 50, 0, 0, 0, 0]),
        rec(71, [7] * 6),  # task control, all six
        rec(71, [5] * 6),  # stopped
        rec(85, [0, 2]),
    ]
)
write("decode_frame", "pc-startup", startup)

refused = b"".join(
    [
        rec(83, i16s(0, 0, 0), dlc=5),  # wrong DLC
        rec(83, i16s(3601, 0, 0)),  # beyond 100 %
        rec(84, i16s(0, 0, -32768)),
        rec(71, [6, 6, 7, 6, 6, 6]),  # task on one joint only
        rec(71, [4, 0, 0, 0, 0, 0]),  # undefined control type
        rec(85, [4, 0]),
        rec(85, [3, 3]),
        rec(82, [3, 0, 0, 0, 0, 0, 0, 0]),  # gains: not decoded
        rec(110, [0] * 6),  # low resolution
        rec(100, [0] * 6),
        rec(0x123, []),
        rec(0xFFFF, [0xFF] * 8, dlc=255),  # beyond 11 bits, DLC beyond 8
        rec(59, [0] * 6, dlc=8),
        rec(50, [0] * 6, dlc=0),
    ]
)
write("decode_frame", "refused", refused)

# Open loop, then only telemetry ids for a while: the MC's watchdog trips
# after 100 records (0.1 s at one record per ms), then a duty frame resumes.
watchdog = (
    rec(85, [3, 0])
    + rec(71, [6] * 6)
    + rec(83, i16s(360, 360, 360))
    + rec(84, i16s(360, 360, 360))
    + rec(58, [0] * 6) * 110
    + rec(83, i16s(-360, 0, 0))
    + rec(84, i16s(0, 0, 0))
)
write("decode_frame", "watchdog", watchdog)

# ---- encode_command --------------------------------------------------------

nan, inf = math.nan, math.inf
write("encode_command", "duty", b"\x00" + f64s(50.0, -100.0, 12.5) + b"\x10" + f64s(nan, inf, -inf))
write("encode_command", "duty-edges", b"\x10" + f64s(100.02, -99.98, 0.125) + b"\x00" + f64s(1e308, -5e-324, -0.0))
# Selector 1: leg values; bit 4 the leg, bits 5..6 the quantity.
write(
    "encode_command",
    "leg-values",
    b"\x01" + f64s(12.3, 3276.75, -3276.85) + b"\x71" + f64s(0.25, -0.25, 1.7976931348623157e308),
)
write("encode_command", "setpoints", b"\x02" + f64s(127.5, -128.5, 2.5, -2.5, nan, 1e308))
write("encode_command", "foot-battery", b"\x03" + f64s(25.56) + bytes([1, 2, 3, 4]) + b"\x03" + f64s(1e308) + bytes(4))
# Control type codes index ControlType::ALL (5 open loop, 6 task).
write("encode_command", "control-type", b"\x04" + bytes([5] * 6) + b"\x04" + bytes([6, 5, 5, 5, 5, 5]) + b"\x04" + bytes([6] * 6))
write("encode_command", "mode-status", b"\x05" + bytes([3, 1]) + b"\x06" + bytes([19, 0, 2, 5, 30, 99]))
write("encode_command", "scalings", b"\x07" + f64s(0.125, 10.0) + b"\x07" + f64s(1e300, 1e10) + b"\x07" + f64s(1.0, inf))
