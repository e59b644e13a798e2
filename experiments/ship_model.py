"""Put a trained model into the package as the robot's shipped model, with its decision
threshold, validation and test metrics recorded in the checkpoint.

    python -m experiments.ship_model --run runs/mlp --eval runs/mlp/eval-test.json \
        --validation runs/mlp/eval-validation.json --precision float32

--validation is `armfilter evaluate --split all` on a dataset generated apart from the training
data (another --seed: other scenes); the threshold the planner modes use is chosen there by
armfilter.training.evaluate.choose_threshold (the largest state recall with at most FREE_FLAG_LIMIT of the
free states flagged), never on the test data that the recorded metrics come from.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from armfilter.network import FeatureLayout
from armfilter.network.checkpoint import load_model, read_checkpoint, save_model
from armfilter.robots.spec import robot_for
from armfilter.training.evaluate import FREE_FLAG_LIMIT

PACKAGE_MODELS = Path(__file__).resolve().parents[1] / "armfilter" / "network" / "models"


def headline(report: dict) -> dict:
    keep = ("accuracy", "recall", "precision", "false_flag_rate", "TP", "FN", "FP", "TN")
    return {"states": report["states"], "mse": report["mse"], "threshold": report["threshold"],
            "link": {k: report["link"][k] for k in keep}, "state": {k: report["state"][k] for k in keep},
            "at_chosen_threshold": report["chosen_threshold"]}


def sweep_row(report: dict, threshold: float) -> dict:
    """The sweep row of `report` at `threshold` (a swept value)."""
    rows = [r for r in report["sweep"] if abs(r["threshold"] - threshold) < 1e-9]
    if not rows:
        raise SystemExit(f"threshold {threshold:g} is not among the evaluation's swept thresholds")
    return rows[0]


def portable(folder: str) -> str:
    """A data folder as the shipped model records it: relative to where ship_model runs when it
    lies below it, else its name (a user's machine has none of this machine's paths)."""
    path = Path(folder).resolve()
    return str(path.relative_to(Path.cwd())) if path.is_relative_to(Path.cwd()) else path.name


def dataset_seed(folder: str) -> int:
    from armfilter.data import Dataset

    return Dataset(folder).manifest["config"]["seed"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", required=True, help="a training run folder with model.pt")
    parser.add_argument("--eval", required=True, help="armfilter evaluate --json output on the test split")
    parser.add_argument("--validation", required=True,
                        help="armfilter evaluate --split all --json output on a dataset generated with another seed")
    parser.add_argument("--precision", choices=["float32", "bfloat16"], default="float32")
    parser.add_argument("--out", help="default: armfilter/network/models/<robot>.pt")
    args = parser.parse_args(argv)
    evaluation = json.loads(Path(args.eval).read_text())
    validation = json.loads(Path(args.validation).read_text())["dataset"]
    path = Path(args.run) / "model.pt"
    payload = read_checkpoint(path)
    if evaluation["dataset"]["split"] != "test":
        raise SystemExit(f"--eval {args.eval} is of the {evaluation['dataset']['split']!r} split, not the test split")
    if dataset_seed(validation["folder"]) == dataset_seed(payload["info"]["dataset"]):
        raise SystemExit(f"--validation {validation['folder']} was generated with the training data's seed "
                         f"(the same scenes): generate it with another --seed")
    chosen = validation["chosen_threshold"]
    if chosen is None:
        raise SystemExit(f"no swept threshold flags at most {FREE_FLAG_LIMIT:.0%} of the validation data's free states")
    robot = robot_for(payload["robot"], None, f"model {path}")
    layout = FeatureLayout.from_dict(payload["layout"])
    net, payload = load_model(path, robot, layout, payload)
    made = payload["info"]
    init = {"init": {**made["init"], "dataset": portable(str(made["init"]["dataset"]))}} if "init" in made else {}
    info = {**made, **init, "dataset": portable(made["dataset"]), "threshold": chosen["threshold"],
            "precision": args.precision,
            "threshold_rule": f"lowest threshold with at most {FREE_FLAG_LIMIT:.0%} of free validation states flagged",
            "validation": {"folder": portable(validation["folder"]), "states": validation["states"],
                           "at_threshold": chosen},
            "evaluation_precision": evaluation["precision"], "test": headline(evaluation["dataset"]),
            "test_at_threshold": sweep_row(evaluation["dataset"], chosen["threshold"])}
    if "scenes" in evaluation:
        info["mbm_scenes"] = headline(evaluation["scenes"])
        info["mbm_scenes_at_threshold"] = sweep_row(evaluation["scenes"], chosen["threshold"])
    out = Path(args.out) if args.out else PACKAGE_MODELS / f"{robot.name}.pt"
    save_model(out, net, layout, robot, info)
    print(f"shipped {args.run} as {out} ({out.stat().st_size / 1e6:.1f} MB), threshold {chosen['threshold']:g} m, "
          f"{args.precision}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
