"""`nfatc serve`: one process with the simulation runner, the REST API (uvicorn) and the 3D viewer.

Owns process start-up and shut-down only: argument checks (a bad --scenario or --speed prints one
line and returns 2 before anything starts), building the service and the app, starting the
optional viser viewer, running uvicorn in the main thread, and a clean stop on Ctrl-C / SIGTERM
(uvicorn's graceful shutdown is capped at one second; the runner and the viewer are stopped after
it) with exit code 0.  The access policy (:func:`policy_from_args`) comes from the arguments: a
server bound beyond loopback always requires an operator token, generated and printed once on
stderr when none is given.
"""

from __future__ import annotations

import argparse
import logging
import os
import secrets
import signal
import sys
import threading
from types import FrameType
from typing import Any

from nav_core.scenario import ScenarioError, load_scenario

from .api import create_app
from .security import (AccessPolicy, TokenRedactingFilter, build_policy, check_token, is_loopback,
                       origins_of)
from .run_store import RunStore, StoreError, store_path
from .service import FieldError, SimulationService, check_speed
from .timing import tune_interpreter
from .viewer_api import install_viewer_link

logger = logging.getLogger("nfatc.serve")
GRACEFUL_SHUTDOWN_S = 1
TOKEN_ENV = "NFATC_TOKEN"


def parse_speed(text: str) -> float | None:
    """--speed: a real-time factor > 0, or "max" (None)."""
    if text.strip().lower() == "max":
        return None
    try:
        return check_speed(float(text))
    except (ValueError, FieldError):
        raise ValueError(f"--speed must be a number > 0 or 'max', not {text!r}") from None


def policy_from_args(args: argparse.Namespace) -> AccessPolicy:
    """The access policy of ``nfatc serve`` (ValueError naming the bad argument).

    The token is --token, else $NFATC_TOKEN (unless --no-token).  It is required when one is given,
    with --require-token, and always when the API or the viewer binds beyond loopback; a required
    token that was not given is generated and printed once on stderr."""
    host = str(args.host)
    viewer_host = getattr(args, "viewer_host", None) or host
    viewer_port = int(getattr(args, "viewer_port", 0) or 0)
    if not host.strip() or not viewer_host.strip():
        raise ValueError("--host and --viewer-host must not be empty")
    beyond_loopback = not is_loopback(host) or bool(viewer_port and not is_loopback(viewer_host))
    token = getattr(args, "token", None)
    if getattr(args, "no_token", False):
        if beyond_loopback:
            raise ValueError(f"--no-token is not allowed when serving beyond loopback (--host {host}, "
                             f"--viewer-host {viewer_host}); give --token or let nfatc serve generate one")
        if token is not None or getattr(args, "require_token", False):
            raise ValueError("--no-token contradicts --token and --require-token")
    elif token is None:
        token = os.environ.get(TOKEN_ENV) or None
    if token is not None:
        try:
            check_token(token)
        except ValueError as error:
            raise ValueError(f"--token / ${TOKEN_ENV}: {error}") from None
    required = token is not None or bool(getattr(args, "require_token", False)) or beyond_loopback
    generated = required and token is None
    if generated:
        token = secrets.token_urlsafe(24)
    try:
        policy = build_policy(host=host, port=int(args.port), viewer_host=viewer_host, viewer_port=viewer_port,
                              token=token, require_token=required,
                              trusted_hosts=getattr(args, "trusted_host", None) or (),
                              allowed_origins=getattr(args, "allowed_origin", None) or ())
    except ValueError as error:      # pydantic's ValidationError is a ValueError
        messages = [e.get("msg", str(e)) for e in getattr(error, "errors", lambda: [])()] or [str(error)]
        raise ValueError("; ".join(m.removeprefix("Value error, ") for m in messages)) from None
    if generated:
        print(f"nfatc serve: access token: {token}", file=sys.stderr, flush=True)
    return policy


def _fail(message: str) -> int:
    print(f"nfatc serve: {' '.join(message.split())}", file=sys.stderr)
    return 2


def start_viewer(service: SimulationService, host: str, port: int, token: str | None = None) -> Any | None:
    """The viser viewer, started; None (with a warning) if it is not available or fails to start."""
    try:
        from .viewer import ViserViewer
    except ImportError as error:
        logger.warning("3D viewer not available (%s); serving without it", error)
        return None
    try:
        viewer = ViserViewer(service, host=host, port=port, token=token)
        viewer.start()
    except Exception as error:    # the API is still useful without the viewer
        logger.warning("3D viewer did not start on port %d (%s); serving without it", port, error)
        return None
    return viewer


def open_store(args: argparse.Namespace) -> RunStore | None:
    """The run store of ``nfatc serve`` / ``nfatc run --record``: --data-dir, else $NFATC_DATA_DIR, else
    the user's data directory; None with --no-record."""
    if getattr(args, "no_record", False):
        return None
    data_dir = getattr(args, "data_dir", None) or os.environ.get("NFATC_DATA_DIR") or None
    return RunStore(store_path(data_dir))


def _warm_kernels() -> None:
    """Compile (or load from numba's cache) the step kernels before serving, so the first step that
    needs one does not stall the runner for seconds; a failure only leaves the numpy kernels."""
    from nav_core import compiled
    try:
        seconds = compiled.warm_up()
    except Exception as error:   # a numba that cannot compile here: run on numpy, and say so
        os.environ[compiled.KERNEL_ENV] = "numpy"
        logger.warning("compiled kernels unavailable (%s): running the numpy kernels", error)
        return
    logger.info("step kernels: %s%s", compiled.kernel_name(), f" (ready in {seconds:.1f} s)" if seconds else "")


def serve_command(args: argparse.Namespace) -> int:
    """Run the service until Ctrl-C / SIGTERM; 0 on a clean stop, 2 on bad arguments, 1 if it cannot bind."""
    try:
        speed = parse_speed(str(args.speed))
    except ValueError as error:
        return _fail(str(error))
    for name, low in (("max_aircraft", 1), ("max_uploads", 0)):
        if getattr(args, name) < low:
            return _fail(f"--{name.replace('_', '-')} must be >= {low}, not {getattr(args, name)}")
    if not 0.001 <= args.max_body_mb <= 1024:
        return _fail(f"--max-body-mb must be in 0.001..1024, not {args.max_body_mb:g}")
    from nav_core import compiled
    try:
        compiled.kernel_name()           # NFATC_KERNEL: numpy, numba, or unset
    except (ValueError, RuntimeError) as error:
        return _fail(str(error))
    for name in ("port", "viewer_port"):
        value = getattr(args, name)
        if not 0 <= value <= 65535:
            return _fail(f"--{name.replace('_', '-')} must be in 0..65535, not {value}")
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        return _fail(f"bad --scenario {args.scenario!r}: {error}")
    try:
        policy = policy_from_args(args)
    except ValueError as error:
        return _fail(str(error))

    try:
        store = open_store(args)
    except (StoreError, OSError) as error:
        return _fail(f"cannot open the run store: {error}")
    try:
        service = SimulationService(scenario, speed=speed, paused=bool(args.paused), max_aircraft=args.max_aircraft,
                                    max_uploads=args.max_uploads, store=store, fresh=bool(args.fresh),
                                    step_process=bool(getattr(args, "step_process", False)))
    except (FieldError, OSError) as error:
        if store is not None:
            store.close()
        return _fail(f"bad --scenario {args.scenario!r}: {error}")
    if service.run_id is not None:
        logger.info("recording run %d in %s", service.run_id, store.path)

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    _warm_kernels()
    tune_interpreter()          # a request waits less for the interpreter lock behind a step
    import uvicorn

    stop_requested = False
    server: uvicorn.Server | None = None

    def request_stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stop_requested
        stop_requested = True
        stop_service()
        if server is not None:
            server.should_exit = True

    def stop_service() -> None:
        """A multi-step request in flight ends at the next step instead of holding uvicorn's graceful
        shutdown until its timeout (from a thread: no locks taken inside a signal handler)."""
        threading.Thread(target=service.request_shutdown, name="nfatc-shutdown", daemon=True).start()

    class Server(uvicorn.Server):
        """uvicorn's server, which also tells the service when a signal asks it to stop (uvicorn
        takes SIGINT / SIGTERM over while it runs)."""

        def handle_exit(self, sig: int, frame: FrameType | None) -> None:
            stop_service()
            super().handle_exit(sig, frame)

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    viewer = None
    exit_code = 0
    try:
        viewer_host = getattr(args, "viewer_host", None) or args.host
        if args.viewer_port:
            viewer = start_viewer(service, viewer_host, args.viewer_port, token=policy.token)
        if viewer is not None and viewer.port != args.viewer_port:     # viser took another free port
            policy = policy.model_copy(update={"allowed_origins": [
                *policy.allowed_origins, *origins_of(viewer_host, viewer.port)]})
        app = create_app(service, viewer_port=getattr(viewer, "port", None) if viewer is not None else None,
                         policy=policy, max_body=int(args.max_body_mb * 1024 * 1024))
        install_viewer_link(app, viewer)       # the console <-> viewer link (ahead of the /api fallback)
        config = uvicorn.Config(app, host=args.host, port=args.port, log_level="info", lifespan="off",
                                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
        server = Server(config)
        for name in ("uvicorn.error", "uvicorn.access"):      # the stream's ?token= stays out of the logs
            logging.getLogger(name).addFilter(TokenRedactingFilter())
        service.start_runner()
        logger.info("serving %s on http://%s:%d (speed %s, %s; %s)", scenario.name, args.host, args.port,
                    "max" if speed is None else f"{speed:g}", "paused" if args.paused else "running",
                    "changes need the operator token" if policy.require_token else "no token")
        if not stop_requested:
            try:
                server.run()
            except SystemExit as error:    # uvicorn exits this way when it cannot bind
                exit_code = error.code if isinstance(error.code, int) else 1
    finally:
        if viewer is not None:
            try:
                viewer.stop()
            except Exception as error:
                logger.warning("3D viewer did not stop cleanly: %s", error)
        service.close()                 # the runner, a last checkpoint, the store
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    logger.info("stopped")
    return exit_code
