"""Benchmark of the late-warp compositor: every warp as a ratio to a plain textured copy of the
same size, measured in one run on one GL context (see warp/benchmark.py for the method).

    .venv/bin/python bench/warp_compositor.py            # 2 x 1080 x 1200, 9 repeats
    .venv/bin/python bench/warp_compositor.py --quick    # 2 x 270 x 300, 3 repeats (seconds)
    .venv/bin/python bench/warp_compositor.py --markdown # the table for bench/RESULTS-warp.md
    .venv/bin/python bench/warp_compositor.py --forward-cells 12,16,32  # + forward cell-size sweep
"""

from __future__ import annotations

import argparse
import json
import sys


def markdown(r: dict) -> str:
    rows = ["| case | median ms / stereo frame | fastest ms | × blit (median of neighbour pairs) | × blit (fastest / fastest) |", "| --- | ---: | ---: | ---: | ---: |"]
    for name, c in r["cases"].items():
        ratio = r["ratios_to_blit"].get(name)
        fastest_ratio = c.get("ratio_fastest")
        fastest = c.get("min_ms")
        if c.get("ms"):
            rows.append(f"| {name} | {c['ms']:.2f} | {'' if fastest is None else f'{fastest:.2f}'} | {ratio:.2f} | {'' if fastest_ratio is None else f'{fastest_ratio:.2f}'} |")
        else:
            rows.append(f"| {name} | n/a | | {c.get('error', '')} | |")
    rows += ["", "| target | measured | ceiling | |", "| --- | ---: | ---: | --- |"]
    for name, t in r["targets"].items():
        ok = t["ratio"] is not None and t["ratio"] <= t["max"]
        rows.append(f"| {name} | {t['ratio']:.2f} | {t['max']} | {'met' if ok else 'MISSED'} |")
    if "forward_cell_error" in r:
        rows += ["", "| forward cell | MAE, 10 cm sideways (1/255) |", "| --- | ---: |"]
        rows += [f"| {cell} | {err:.2f} |" for cell, err in r["forward_cell_error"].items()]
    return f"renderer: `{r['renderer']}`, frame {r['size']}, median of {r['repeats']}\n\n" + "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    from warp.benchmark import format_results, run_benchmark
    from warp.cli import parse_size
    from warp.errors import WarpError

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small frame, 3 repeats")
    p.add_argument("--size", metavar="WxH", help="per-eye size (default 1080x1200)")
    p.add_argument("--repeats", type=int, help="timed repeats per case (default 9, --quick 3)")
    p.add_argument("--forward-cells", metavar="C,C,...", help="also time the forward depth warp at these cell sizes (px) and report its error per cell size")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--json", action="store_true", help="print the raw results as JSON")
    g.add_argument("--markdown", action="store_true", help="print markdown tables")
    a = p.parse_args(argv)
    try:
        size = parse_size(a.size, "--size") if a.size else ((270, 300) if a.quick else (1080, 1200))
        cells = tuple(int(c) for c in a.forward_cells.split(",")) if a.forward_cells else ()
        results = run_benchmark(size, repeats=a.repeats or (3 if a.quick else 9), forward_cells=cells)
    except WarpError as err:
        print(f"error: {err.line()}", file=sys.stderr)
        return 2
    print(json.dumps(results, indent=2) if a.json else markdown(results) if a.markdown else format_results(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
