"""The ``cosim train`` and ``cosim predict`` commands (parsers load nothing beyond the standard library)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path


def add_parsers(sub) -> dict:
    p = sub.add_parser("train", help="train a BehaviorNet head (city, log or agent) on labelled scenarios",
                       description="Train BehaviorNet, a LaneGCN-style network over the lane graph and 2 s of every "
                                   "nearby agent's history, to predict IDM parameters: the city (labels from a "
                                   "cosim fit --level city file), the log's cluster (a --level log fit and its "
                                   "cosim cluster file) or every agent's parameters (a --level agent fit). Writes "
                                   "MODEL_DIR/model.pt, model.json and curve.png.")
    p.add_argument("scenarios", nargs="+", type=Path, metavar="SCENARIO", help="scenario folders (searched)")
    p.add_argument("--head", choices=("city", "log", "agent"), required=True)
    p.add_argument("--fits", type=Path, required=True, metavar="FITS.json",
                   help="cosim fit output of the level the head needs (city, log or agent)")
    p.add_argument("--clusters", type=Path, metavar="CLUSTERS.json", help="cosim cluster output (log head)")
    p.add_argument("--hold-out-city", metavar="CITY", help="leave this city's logs out of training")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL_DIR")
    p.add_argument("--epochs", type=int, default=30, help="at most so many epochs (default 30; early stopping)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate (default 1e-3, cosine to 1e-4)")
    p.add_argument("--batch", type=int, default=32, help="scenes per batch (default 32)")
    p.add_argument("--seed", type=int, default=0, help="weights, split and shuffling (default 0)")
    p.add_argument("--patience", type=int, default=6, help="stop after so many epochs without a better val loss")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--train-every-s", type=float, default=1.0,
                   help="train on a log's anchors every so many seconds only (default 1: all; val: --val-every-s): "
                        "more logs with fewer anchors each generalise better for the same training time")
    p.add_argument("--leaders", action="store_true",
                   help="give ActorNet each actor's leader per history step (1 / gap, closing speed, presence)")
    p.add_argument("--val-every-s", type=float, default=1.0,
                   help="evaluate val on a log's anchors every so many seconds only (default 1: all): with thousands "
                        "of val logs every anchor every epoch is a large share of the training time")
    p.add_argument("--hidden", type=int, default=64, help="feature width (default 64)")
    p.add_argument("--map-blocks", type=int, default=1, help="LaneConv blocks of MapNet (default 1)")
    p.add_argument("--l2l-blocks", type=int, default=1, help="LaneConv blocks of the lane-to-lane fusion (default 1)")
    p.add_argument("--context-layers", type=int, default=1, help="layers per A2L / L2A / A2A stage (default 1)")
    p.add_argument("--actor-channels", default="32,64", metavar="C1,C2,...",
                   help="ActorNet's feature pyramid widths, one per level (default 32,64)")
    p.add_argument("--a2a-radius", type=float, default=100.0, metavar="M",
                   help="actor-to-actor pairs within this distance (default 100 m, LaneGCN's; fewer pairs, less "
                        "inference time at many agents)")
    p.add_argument("--quiet", action="store_true", help="no progress bars (a line per epoch is still printed)")

    p = sub.add_parser("predict", help="BehaviorNet's IDM parameters for scenarios, every 1 s",
                       description="Predict with a model directory or a shipped checkpoint (shipped:city, "
                                   "shipped:log, shipped:agent) at every anchor of every scenario (every 1 s "
                                   "once 2 s of history lie before it) and write PRED.json.")
    p.add_argument("model", metavar="MODEL_DIR|shipped:HEAD")
    p.add_argument("scenarios", nargs="+", type=Path, metavar="SCENARIO", help="scenario folders (searched)")
    p.add_argument("--out", type=Path, required=True, metavar="PRED.json")
    p.add_argument("--report", type=Path, metavar="DIR",
                   help="also evaluate the predictions: DIR/evaluation.md and evaluation.json (city head: accuracy "
                        "and confusion; log head: top-1/top-3 against the logs' clusters and two baselines, needs "
                        "--fits; agent head: MAE against the truth of synthetic logs and against --fits)")
    p.add_argument("--fits", type=Path, metavar="FITS.json",
                   help="--report: a --level log fit (log head) or --level agent fit (agent head) of the scenarios")
    p.add_argument("--city-fits", type=Path, metavar="FITS.json",
                   help="--report, log head: a --level city fit, for the nearest-to-the-city-fit baseline")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return {"train": cmd_train, "predict": cmd_predict}


def cmd_train(args) -> int:
    from cosim.errors import CosimError

    for name in ("epochs", "batch", "hidden", "map_blocks", "l2l_blocks", "context_layers", "patience"):
        if getattr(args, name) < 1:
            raise CosimError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if not args.lr > 0:
        raise CosimError(f"--lr must be positive, got {args.lr}")
    try:
        channels = tuple(int(c) for c in args.actor_channels.split(","))
    except ValueError:
        channels = ()
    if not channels or min(channels) < 1:
        raise CosimError(f"--actor-channels must be positive integers separated by commas, got {args.actor_channels!r}")
    if not 0.0 < args.a2a_radius <= 1000.0:
        raise CosimError(f"--a2a-radius must be in (0, 1000] m, got {args.a2a_radius}")
    for name in ("train_every_s", "val_every_s"):
        if not getattr(args, name) >= 1.0:
            raise CosimError(f"--{name.replace('_', '-')} must be at least 1 (the anchors are 1 s apart), got "
                             f"{getattr(args, name)}")
    from cosim.learning.batch import Radii
    from cosim.learning.labels import read_labels
    from cosim.learning.samples import SampleSettings
    from cosim.learning.train import TrainOptions, train
    from cosim.scenario import find_scenarios

    labels = read_labels(args.head, args.fits, args.clusters, args.hold_out_city)
    folders = find_scenarios(args.scenarios)
    options = TrainOptions(epochs=args.epochs, lr=args.lr, batch=args.batch, seed=args.seed, patience=args.patience,
                           device=args.device, train_every_s=args.train_every_s,
                           val_every_s=args.val_every_s)
    architecture = {"hidden": args.hidden, "map_blocks": args.map_blocks, "l2l_blocks": args.l2l_blocks,
                    "context_layers": args.context_layers, "actor_channels": channels,
                    "radii": Radii(a2a=args.a2a_radius)}
    command = "cosim " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["train"] else ""
    files = tuple(f for f in (args.fits, args.clusters) if f is not None)
    doc = train(folders, labels, args.out, options, architecture, SampleSettings(leaders=args.leaders),
                hold_out_city=args.hold_out_city, label_files=files, command=command, progress=not args.quiet,
                report_epochs=True)
    val = doc["metrics"]["val"]
    shown = (f"val top-1 {val['top1']:.3f} per anchor, {val['log_top1']:.3f} per log" if "top1" in val
             else f"val MAE {val.get('mae')}")
    print(f"{doc['head']} head: {doc['training']['epochs_run']} epochs (best {doc['training']['best_epoch']}), "
          f"{shown} -> {args.out}")
    return 0


def cmd_predict(args) -> int:
    import json

    from cosim.fileio import atomic_write_text
    from cosim.learning.predict import predict
    from cosim.scenario import find_scenarios

    folders = find_scenarios(args.scenarios)
    doc = predict(args.model, folders, progress=not args.quiet)
    report = None
    if args.report is not None:
        from cosim.fileio import atomic_folder
        from cosim.learning.evaluate import evaluate_prediction, report_markdown
        from cosim.learning.predict import load_model

        report = evaluate_prediction(doc, load_model(args.model).doc, folders, args.fits, args.city_fits)
    atomic_write_text(args.out, json.dumps(doc, indent=1))
    anchors = sum(len(s["anchors"]) for s in doc["scenarios"].values())
    print(f"{doc['head']} predictions at {anchors} anchors of {len(doc['scenarios'])} scenarios -> {args.out}")
    if report is not None:
        with atomic_folder(args.report) as tmp:
            (tmp / "evaluation.json").write_text(json.dumps(report, indent=1))
            (tmp / "evaluation.md").write_text(report_markdown(doc["head"], report))
        print(report_markdown(doc["head"], report), end="")
    return 0
