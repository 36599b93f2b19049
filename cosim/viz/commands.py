"""The ``cosim report`` and ``cosim render`` commands (parsers load nothing beyond the standard library)."""

from __future__ import annotations

from pathlib import Path


def add_parsers(sub) -> dict:
    p = sub.add_parser("report", help="Markdown and PNG report of a sweep or a run folder",
                       description="Sensitivity curves of the score against every swept parameter per planner and "
                                   "city (mean and spread over scenarios), heatmaps of two-parameter sweeps, "
                                   "per-city tables, as DIR/report.md plus PNGs.")
    p.add_argument("source", type=Path, metavar="RESULTS.sqlite|RUN_DIR")
    p.add_argument("--out", type=Path, required=True, help="the report folder")

    p = sub.add_parser("render", help="bird's-eye picture or animation of one run",
                       description="Draw a run's scenario (lanes blue, ego yellow, agents grey, time stamps) as a "
                                   "PNG (a strip of frames), a GIF or an MP4 (MP4 needs: pip install 'cosim[video]').")
    p.add_argument("run", type=Path, metavar="RUN_DIR/<scenario_id>", help="one scenario folder of a cosim run")
    p.add_argument("--out", type=Path, required=True, help="FILE.png, FILE.gif or FILE.mp4")
    p.add_argument("--plans", action="store_true",
                   help="also draw the planner's trajectory at each step, and the proposals it weighed (PDM-Closed)")
    p.add_argument("--fps", type=int, default=10, help="animation frames per second (default 10: real time)")
    p.add_argument("--frame", choices=("follow", "fixed"), default="follow",
                   help="follow: a 120 m square around the ego (default); fixed: one view holding the whole drive")

    p = sub.add_parser("board", help="a static results site (index.html) over run folders and sweep databases",
                       description="Write a browsable site that opens from disk with no server and no network: the "
                                   "runs' NR-CLS / R-CLS tables (overall, per city, per scenario type) and every "
                                   "scenario result, sortable and filterable; a page per scenario with its metrics, "
                                   "validity flags and a replay of each run (plan and proposals included); and "
                                   "compare.html, two runs side by side on the scenarios they share.")
    p.add_argument("sources", nargs="+", type=Path, metavar="RUNS_OR_RESULTS",
                   help="cosim run folders (or folders holding many, e.g. a demo's) and sweep .sqlite databases")
    p.add_argument("--out", type=Path, required=True, metavar="SITE", help="the site folder (replaced whole)")
    p.add_argument("--gifs", action="store_true",
                   help="also embed a cosim render GIF per scenario and run (several seconds each; reused on a "
                        "rebuild where the run is unchanged)")
    p.add_argument("--workers", type=int, default=1, help="processes rendering GIFs (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return {"report": cmd_report, "render": cmd_render, "board": cmd_board}


def cmd_report(args) -> int:
    from cosim.viz.sweep_report import write_report

    path = write_report(args.source, args.out)
    print(f"report -> {path}")
    return 0


def cmd_render(args) -> int:
    from cosim.viz.render import render_run

    render_run(args.run, args.out, plans=args.plans, fps=args.fps, frame=args.frame)
    print(f"render -> {args.out}")
    return 0


def cmd_board(args) -> int:
    from cosim.errors import CosimError

    if args.workers < 1:
        raise CosimError(f"--workers must be at least 1, got {args.workers}")
    from cosim.viz.board import write_board

    index = write_board(args.sources, args.out, gifs=args.gifs, workers=args.workers, progress=not args.quiet)
    print(f"board -> {index} (open it in a browser; no server needed)")
    return 0
