"""The `nfatc` command line: `run` (headless fast-time), `figures` (the paper's plots), `serve` (the service),
`replay` (a recorded run in the 3D viewer).

Owns argument parsing and exit codes only: a bad scenario or argument prints one message naming the
problem and exits 2; everything else is delegated (nav_core for runs, server.runtime for serve,
server.figures for plots, server.report for summaries, server.replay for replays).
"""

from __future__ import annotations

import argparse
import sys

from .batch_cli import BATCH_COMMANDS, add_batch_parsers, batch_dispatch


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nfatc", description="NF-ATC: decentralised navigation-function ATC simulation")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="headless fast-time run of a scenario, with a summary")
    run.add_argument("scenario", help="bundled scenario name or path to a YAML/JSON file")
    run.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    run.add_argument("--dt", type=float, default=None, help="time step in s (default: the scenario's)")
    run.add_argument("--json", dest="json_out", default=None, help="write the summary as JSON here")
    run.add_argument("--csv", dest="csv_out", default=None, help="write trajectories (t, callsign, x, y, heading, speed) here")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--record", action="store_true", help="record the run in the run store (as nfatc serve does)")
    run.add_argument("--data-dir", default=None, metavar="DIR",
                     help="the run store's directory (default: $NFATC_DATA_DIR, else the user's data directory)")

    figures = sub.add_parser("figures", help="PNG figures of the paper (shapes, Phi cuts and maps, trajectories)")
    figures.add_argument("--out", default="figures", help="output directory")

    replay = sub.add_parser("replay", help="play a recorded run into the 3D viewer (read-only)")
    replay.add_argument("run", metavar="RUN", help="the run's id (see GET /api/runs), or 'latest'")
    replay.add_argument("--data-dir", default=None, metavar="DIR",
                        help="the run store's directory (default: $NFATC_DATA_DIR, else the user's data directory)")
    replay.add_argument("--host", default="127.0.0.1", help="address the viewer binds to")
    replay.add_argument("--viewer-port", type=int, default=8080, help="viser viewer port (0: any free port)")
    replay.add_argument("--speed", default="1.0", help="playback rate: sim seconds per wall second (changeable in "
                                                       "the viewer)")

    serve = sub.add_parser("serve", help="the live simulation service (REST API, console, 3D viewer)")
    serve.add_argument("--scenario", default="sector_random_50", help="bundled scenario name or path")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--viewer-port", type=int, default=8080, help="viser 3D viewer port (0: none)")
    serve.add_argument("--speed", default="1.0", help="real-time factor, or 'max' for as fast as possible")
    serve.add_argument("--paused", action="store_true", help="load the scenario but do not start the clock")
    store = serve.add_argument_group("run store", "every run is recorded (events, operator commands, checkpoints, "
                                                  "1 Hz trajectories) and a restart goes on with the last one")
    store.add_argument("--data-dir", default=None, metavar="DIR",
                       help="where the run store lives (default: $NFATC_DATA_DIR, else the user's data directory)")
    store.add_argument("--fresh", action="store_true", help="start --scenario anew instead of resuming the last run")
    store.add_argument("--no-record", action="store_true", help="keep nothing (no store, nothing resumed)")
    serve.add_argument("--viewer-host", default=None, help="address the 3D viewer binds to (default: --host)")
    serve.add_argument("--step-process", action="store_true",
                       help="compute the runner's steps in a child process (the API never waits for the step's "
                            "interpreter lock; for large worlds)")
    limits = serve.add_argument_group("limits")
    limits.add_argument("--max-aircraft", type=int, default=20_000, metavar="N",
                        help="aircraft one world may hold (loads and spawns beyond it are refused)")
    limits.add_argument("--max-body-mb", type=float, default=16.0, metavar="MB", help="largest request body")
    limits.add_argument("--max-uploads", type=int, default=200, metavar="N", help="uploaded scenarios kept")
    access = serve.add_argument_group("access control", "reads never need the token; changes do when it is "
                                                        "required (always when bound beyond loopback)")
    access.add_argument("--token", default=None, help="the operator token (default: $NFATC_TOKEN; generated and "
                                                      "printed once when bound beyond loopback or --require-token)")
    access.add_argument("--require-token", action="store_true", help="require the token on loopback too")
    access.add_argument("--no-token", action="store_true", help="no token (loopback only; ignores $NFATC_TOKEN)")
    access.add_argument("--trusted-host", action="append", default=[], metavar="NAME",
                        help="a Host name clients may use besides localhost/127.0.0.1/::1 (repeatable)")
    access.add_argument("--allowed-origin", action="append", default=[], metavar="ORIGIN",
                        help="a web origin (http://host:port) allowed to send commands (repeatable)")
    add_batch_parsers(sub)      # batch, report (server.batch_cli)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "run":
        from .run_cli import run_command
        return run_command(args)
    if args.command == "replay":
        from .replay import replay_command
        return replay_command(args)
    if args.command in BATCH_COMMANDS:
        return batch_dispatch(args)
    if args.command == "figures":
        from .figures import figures_command
        return figures_command(args)
    from .runtime import serve_command
    return serve_command(args)


if __name__ == "__main__":
    sys.exit(main())
