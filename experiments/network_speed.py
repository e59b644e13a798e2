"""Inference speed of the depth network's architectures, measured side by side in one run:
the training path (eval mode), the fast float32 path and the fast bfloat16 path, us/state.

    python -m experiments.network_speed --batch 1024 8192 --out network_speed

Speed does not depend on the weights, so fresh networks are timed; each figure is the median
of several runs on the same random inputs.
"""
from __future__ import annotations

import argparse
import sys

import torch

from armfilter.network.model import CollisionDepthNet, FastNet, NetConfig
from armfilter.util.io import write_atomic, write_json
from armfilter.util.timing import median_seconds

ARCHITECTURES = {
    "kan-paper (grid 4, order 2)": NetConfig(head="kan"),
    "kan (grid 5, order 3)": NetConfig(grid_size=5, spline_order=3),
    "kan [256, 32, 8]": NetConfig(widths=(256, 32, 8)),
    "mlp [256, 128, 64, 8]": NetConfig(head="mlp"),
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, nargs="+", default=[1024, 8192])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", help="output path without extension")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    x_all = torch.randn(max(args.batch), 1854) * 0.05
    rows = []
    for name, config in ARCHITECTURES.items():
        net = CollisionDepthNet(config).eval()
        paths = {"training path": lambda x: net(x), "fast float32": FastNet(net),
                 "fast bfloat16": FastNet(net, torch.bfloat16)}
        params = sum(p.numel() for p in net.parameters())
        for batch in args.batch:
            x = x_all[:batch]
            for path, fn in paths.items():
                with torch.inference_mode():
                    seconds = median_seconds(lambda: fn(x), repeats=args.repeats)
                rows.append({"architecture": name, "parameters": params, "path": path, "batch": batch,
                             "us_per_state": seconds / batch * 1e6})
                print(f"{name:28s} {path:14s} batch {batch:5d}: {rows[-1]['us_per_state']:7.2f} us/state", file=sys.stderr)
    lines = [f"torch {torch.__version__}, {torch.get_num_threads()} threads, median of {args.repeats}", "",
             "| architecture | parameters | path | " + " | ".join(f"batch {b} (us/state)" for b in args.batch) + " |",
             "|---|---|---|" + "---|" * len(args.batch)]
    for name in ARCHITECTURES:
        for path in ("training path", "fast float32", "fast bfloat16"):
            cells = [next(r for r in rows if r["architecture"] == name and r["path"] == path and r["batch"] == b)
                     for b in args.batch]
            lines.append(f"| {name} | {cells[0]['parameters']:,} | {path} | "
                         + " | ".join(f"{c['us_per_state']:.2f}" for c in cells) + " |")
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        write_json(args.out + ".json", {"threads": torch.get_num_threads(), "rows": rows})
        write_atomic(args.out + ".md", table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
