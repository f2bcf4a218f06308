"""`nfatc batch` and `nfatc report`: their arguments, messages and exit codes.

Owns the two subcommands' parsers (:func:`add_batch_parsers`, called by server.cli) and their
commands (:func:`batch_dispatch`).  A bad experiment file or argument prints one line naming the
field and exits 2; the work is delegated to server.batch (runs) and server.report (tables, plots).
Imports of Dask, DuckDB and matplotlib are deferred to the commands, so `nfatc --help` stays fast.
"""

from __future__ import annotations

import argparse
import sys

BATCH_COMMANDS = ("batch", "report")

CLUSTER_HELP = """\
on one machine the runs go to a LocalCluster of single-threaded worker processes (--workers, default
one per core; --workers 0 runs them in this process, one after the other).  On several machines:
  dask scheduler                                   # on one machine: prints tcp://HOST:8786
  dask worker tcp://HOST:8786 --nthreads 1         # on each other machine, once per core
  nfatc batch EXPERIMENT.yaml --out DIR --scheduler tcp://HOST:8786
The project must be installed in every worker's environment (the workers import nav_core and
server.batch); only this machine writes DIR.  Rerunning the same command resumes: finished runs are
skipped.  Exit status: 0, 1 if some run raised (recorded with its error), 2 on a bad file or argument."""


def add_batch_parsers(sub: argparse._SubParsersAction) -> None:
    """Add the `batch` and `report` subcommands to the `nfatc` parser."""
    batch = sub.add_parser("batch", help="seeded Monte-Carlo / parameter sweep of an experiment on Dask, "
                                         "results as Parquet", epilog=CLUSTER_HELP,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    batch.add_argument("experiment", metavar="EXPERIMENT", help="experiment YAML file, or a bundled experiment's "
                                                               "name (scenarios/experiments)")
    batch.add_argument("--out", required=True, metavar="DIR", help="output directory (created; reused to resume)")
    batch.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="an existing Dask scheduler (tcp://host:8786) instead of a local cluster")
    batch.add_argument("--workers", type=int, default=None, metavar="N",
                       help="local worker processes (default: one per core; 0: no Dask, a plain loop)")
    batch.add_argument("--retry-errors", action="store_true", help="run again the runs recorded with an error")
    batch.add_argument("--no-progress", action="store_true", help="no progress bar")

    report = sub.add_parser("report", help="tables and plots (PNG, one self-contained HTML page) of a batch's "
                                           "results")
    report.add_argument("directory", metavar="DIR", help="the output directory of `nfatc batch`")
    report.add_argument("--out", default=None, metavar="DIR", help="where the report goes (default: DIR/report)")


def _fail(command: str, message: str) -> int:
    print(f"nfatc {command}: error: {message}", file=sys.stderr)
    return 2


def batch_command(args: argparse.Namespace) -> int:
    from .experiment import ExperimentError, resolve_experiment_path

    if args.workers is not None and args.workers < 0:
        return _fail("batch", "--workers must be >= 0")
    if args.workers is not None and args.scheduler:
        return _fail("batch", "--workers: not with --scheduler (the scheduler's workers run the tasks)")
    path = resolve_experiment_path(args.experiment)
    if not path.exists():
        return _fail("batch", f"experiment: no file or bundled experiment named {args.experiment!r}")
    from .batch import run_batch

    try:
        result = run_batch(path, args.out, scheduler=args.scheduler, workers=args.workers,
                           retry_errors=args.retry_errors, progress=not args.no_progress)
    except ExperimentError as error:
        return _fail("batch", str(error))
    except OSError as error:      # --out not writable, or the scheduler out of reach (TimeoutError)
        return _fail("batch", str(error) or type(error).__name__)
    except KeyboardInterrupt:
        print(f"nfatc batch: interrupted; finished runs are kept in {args.out}, rerun the same command to "
              f"resume", file=sys.stderr)
        return 130
    print(f"nfatc batch: {result.runs} runs ({result.resumed} resumed, {result.ran} run now), "
          f"{result.failing} failing, {result.errors} errors, {result.wall_s:.1f} s; results in {args.out} "
          f"(report: nfatc report {args.out})")
    return 1 if result.errors else 0


def report_command(args: argparse.Namespace) -> int:
    from .report import ReportError, write_report

    try:
        report = write_report(args.directory, args.out)
    except ReportError as error:
        return _fail("report", str(error))
    print(report.text)
    print(f"nfatc report: {report.html} ({len(report.pngs)} plots)")
    return 0


def batch_dispatch(args: argparse.Namespace) -> int:
    return batch_command(args) if args.command == "batch" else report_command(args)
