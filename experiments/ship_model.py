"""Put a trained model into the package as the robot's shipped model, with its decision
threshold and test metrics recorded in the checkpoint.

    python -m experiments.ship_model --run runs/mlp --eval runs/mlp/eval-float32.json --precision float32

The threshold is the lowest one at which at most 1% of the free test states are flagged.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from armfilter import Robot
from armfilter.checkpoint import load_model, read_checkpoint, save_model
from armfilter.features import FeatureLayout

PACKAGE_MODELS = Path(__file__).resolve().parents[1] / "armfilter" / "models"


def headline(report: dict) -> dict:
    keep = ("accuracy", "recall", "precision", "false_flag_rate", "TP", "FN", "FP", "TN")
    return {"states": report["states"], "mse": report["mse"], "threshold": report["threshold"],
            "link": {k: report["link"][k] for k in keep}, "state": {k: report["state"][k] for k in keep},
            "at_1pct_false_flags": report["threshold_for_1pct_false_flags"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", required=True, help="a training run folder with model.pt")
    parser.add_argument("--eval", required=True, help="armfilter evaluate --json output for that model")
    parser.add_argument("--precision", choices=["float32", "bfloat16"], default="float32")
    parser.add_argument("--out", help="default: armfilter/models/<robot>.pt")
    args = parser.parse_args(argv)
    evaluation = json.loads(Path(args.eval).read_text())
    chosen = evaluation["dataset"]["threshold_for_1pct_false_flags"]
    if chosen is None:
        raise SystemExit("the evaluation has no threshold with at most 1% free states flagged")
    path = Path(args.run) / "model.pt"
    payload = read_checkpoint(path)
    robot = Robot.load(payload["robot"]["name"])
    layout = FeatureLayout.for_robot(robot)
    net, payload = load_model(path, robot, layout, payload)
    info = {**payload["info"], "threshold": chosen["threshold"], "precision": args.precision,
            "evaluation_precision": evaluation["precision"], "test": headline(evaluation["dataset"])}
    if "scenes" in evaluation:
        info["mbm_scenes"] = headline(evaluation["scenes"])
    out = Path(args.out) if args.out else PACKAGE_MODELS / f"{robot.name}.pt"
    save_model(out, net, layout, robot, info)
    print(f"shipped {args.run} as {out} ({out.stat().st_size / 1e6:.1f} MB), threshold {chosen['threshold']:g} m, "
          f"{args.precision}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
