"""Benchmark: Rift HID report decoding, as samples per second and as the share of one CPU core
a 1 kHz tracker costs (target: under 5 %).

Measured in one run, on synthetic reports with random 21-bit values:
- ``parse``: devices.rift.parse_dk1_report / parse_dk2_report alone;
- ``driver path``: what the driver thread does per report after hid read returns a list of
  ints: bytes(), parse, device-clock timing, IMUSample construction (ReportAssembler.feed);
- ``header only``: struct-unpacking the report header, the least any decoder must do; the
  ratios say how much the 21-bit unpacking and sample objects add on top.

A 1 kHz tracker in the worst case sends one report per sample (1000 reports/s), so the share
of one core is 1000 x the time per one-sample report.

For comparison the serial framings are timed too (frames already in memory, fed in 256-byte
chunks): parser plus the conversion to an OpenXR quaternion (hatire: scipy Rotation.from_euler).

Usage: .venv/bin/python bench/hid_decode.py [--quick] [--out bench/RESULTS-devices-drivers.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from devices.bitfields import INT21_MAX, INT21_MIN, pack_triple
from devices.rift import ReportAssembler, parse_dk1_report, parse_dk2_report
from devices.serial_imu import HatireParser, TeapotParser, hatire_to_openxr, teapot_to_openxr

RATE_HZ = 1000


def make_reports(model: str, n: int, per_report: int, rng: np.random.Generator) -> list[list[int]]:
    """n reports as hidapi returns them (lists of ints), consecutive timestamps."""
    out = []
    vals = rng.integers(INT21_MIN, INT21_MAX + 1, size=(n, per_report, 6))
    for k in range(n):
        slots = b"".join(pack_triple(*map(int, v[:3])) + pack_triple(*map(int, v[3:]))
                         for v in vals[k])
        newest = (k + 1) * per_report
        if model == "dk1":
            head = struct.pack("<BBHHh", 1, per_report, newest % 65536, 0, 2500)
            body = head + slots.ljust(48, b"\0") + struct.pack("<hhh", 10, -20, 30)
        else:
            head = struct.pack("<BHBHhI", 11, 0, per_report, newest % 65536, 2500, newest * 1000)
            body = head + slots.ljust(32, b"\0") + struct.pack("<hhh", 10, -20, 30)
            body = body.ljust(64, b"\0")
        out.append(list(body))
    return out


def _best_ns_per_item(fn, items, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn(items)
        times.append((time.perf_counter_ns() - t0) / len(items))
    return min(times), statistics.median(times)


def bench(model: str, per_report: int, n: int, repeats: int, rng: np.random.Generator) -> dict:
    raw = make_reports(model, n, per_report, rng)
    as_bytes = [bytes(r) for r in raw]
    parse = parse_dk1_report if model == "dk1" else parse_dk2_report
    header = struct.Struct("<BBHHh" if model == "dk1" else "<BHBHhI")

    def run_header(items):
        for b in items:
            header.unpack_from(b, 0)

    def run_parse(items):
        for b in items:
            parse(b)

    def run_driver(items):
        asm = ReportAssembler(model, anchor_reports=1)
        host = 10**9
        for r in items:
            asm.feed(bytes(r), host)
            host += per_report * 1_000_000

    h_best, _ = _best_ns_per_item(run_header, as_bytes, repeats)
    p_best, p_med = _best_ns_per_item(run_parse, as_bytes, repeats)
    d_best, d_med = _best_ns_per_item(run_driver, raw, repeats)
    return {
        "model": model, "per_report": per_report,
        "header_ns": h_best, "parse_ns": p_best, "parse_med_ns": p_med,
        "driver_ns": d_best, "driver_med_ns": d_med,
        "parse_samples_per_s": per_report * 1e9 / p_best,
        "driver_samples_per_s": per_report * 1e9 / d_best,
        # A 1 kHz tracker sends RATE_HZ / per_report reports per second.
        "core_share_pct": 100.0 * (RATE_HZ / per_report) * d_med / 1e9,
    }


def bench_serial(framing: str, n: int, repeats: int) -> dict:
    if framing == "teapot":
        frames = [b"$\x02" + struct.pack(">4h", 16384, 0, 0, 0) + bytes([0, k & 0xFF]) + b"\r\n"
                  for k in range(n)]
    else:
        frames = [struct.pack("<HH6fH", 0xAAAA, k % 1000, k * 0.01, 0.5, -0.2, 1.0, 2.0, 3.0, 0x5555)
                  for k in range(n)]
    stream = b"".join(frames)
    chunks = [stream[i:i + 256] for i in range(0, len(stream), 256)]

    def run(_items):
        parser = TeapotParser() if framing == "teapot" else HatireParser()
        for c in chunks:
            for f in parser.feed(c):
                teapot_to_openxr(f.wxyz) if framing == "teapot" else hatire_to_openxr(f)

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        run(None)
        times.append((time.perf_counter_ns() - t0) / n)
    med = statistics.median(times)
    return {"framing": framing, "best_ns": min(times), "med_ns": med,
            "core_share_pct": 100.0 * RATE_HZ * med / 1e9}


def render(rows: list[dict], serial_rows: list[dict], args: argparse.Namespace) -> str:
    lines = [
        "# Device drivers: HID report and serial frame decoding",
        "",
        f"Command: `.venv/bin/python bench/hid_decode.py{' --quick' if args.quick else ''}` "
        f"({args.reports} reports x {args.repeats} repeats per case; best and median per report).",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs shared with other jobs (figures are upper bounds on cost).",
        "",
        "| model | samples/report | header only µs | parse µs | driver path µs (best / median) "
        "| parse / header | driver / parse | samples/s (driver path) | share of one core at 1 kHz |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['per_report']} | {r['header_ns'] / 1000:.2f} | {r['parse_ns'] / 1000:.2f} "
            f"| {r['driver_ns'] / 1000:.2f} / {r['driver_med_ns'] / 1000:.2f} "
            f"| {r['parse_ns'] / r['header_ns']:.1f}x | {r['driver_ns'] / r['parse_ns']:.2f}x "
            f"| {r['driver_samples_per_s']:,.0f} | {r['core_share_pct']:.2f} % |")
    worst = max(r["core_share_pct"] for r in rows)
    lines += [
        "",
        f"Worst case (one sample per report, driver path, median): {worst:.2f} % of one core "
        f"at {RATE_HZ} Hz; target < 5 %: {'met' if worst < 5 else 'NOT met'}.",
        "The driver path is what the driver thread spends per report after `hid.device.read` "
        "returns (list → bytes, parse, device-clock timing, IMUSample objects); the read itself "
        "waits in the kernel and is not counted.",
        "",
        "Serial framings, per frame (parse + quaternion in OpenXR axes):",
        "",
        "| framing | µs per frame (best / median) | share of one core at 1 kHz |",
        "| --- | --- | --- |",
    ]
    for r in serial_rows:
        lines.append(f"| {r['framing']} | {r['best_ns'] / 1000:.2f} / {r['med_ns'] / 1000:.2f} "
                     f"| {r['core_share_pct']:.2f} % |")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer reports and repeats (a few seconds)")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("RESULTS-devices-drivers.md"))
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    args.reports, args.repeats = (2_000, 3) if args.quick else (20_000, 5)
    rng = np.random.default_rng(args.seed)
    rows = [bench(m, k, args.reports, args.repeats, rng)
            for m, k in (("dk1", 1), ("dk1", 3), ("dk2", 1), ("dk2", 2))]
    serial_rows = [bench_serial(f, args.reports, args.repeats) for f in ("teapot", "hatire")]
    text = render(rows, serial_rows, args)
    print(text)
    fd, tmp = tempfile.mkstemp(dir=args.out.parent, prefix=".results-", suffix=".md")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, args.out)
    print(f"written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
