"""`nfatc serve`: one process with the simulation runner, the REST API (uvicorn) and the 3D viewer.

Owns process start-up and shut-down only: argument checks (a bad --scenario or --speed prints one
line and returns 2 before anything starts), building the service and the app, starting the
optional viser viewer, running uvicorn in the main thread, and a clean stop on Ctrl-C / SIGTERM
(uvicorn's graceful shutdown is capped at one second; the runner and the viewer are stopped after
it) with exit code 0.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from types import FrameType
from typing import Any

from nav_core.scenario import ScenarioError, load_scenario

from .api import create_app
from .service import FieldError, SimulationService, check_speed

logger = logging.getLogger("nfatc.serve")
GRACEFUL_SHUTDOWN_S = 1


def parse_speed(text: str) -> float | None:
    """--speed: a real-time factor > 0, or "max" (None)."""
    if text.strip().lower() == "max":
        return None
    try:
        return check_speed(float(text))
    except (ValueError, FieldError):
        raise ValueError(f"--speed must be a number > 0 or 'max', not {text!r}") from None


def _fail(message: str) -> int:
    print(f"nfatc serve: {' '.join(message.split())}", file=sys.stderr)
    return 2


def start_viewer(service: SimulationService, host: str, port: int) -> Any | None:
    """The viser viewer, started; None (with a warning) if it is not available or fails to start."""
    try:
        from .viewer import ViserViewer
    except ImportError as error:
        logger.warning("3D viewer not available (%s); serving without it", error)
        return None
    try:
        viewer = ViserViewer(service, host=host, port=port)
        viewer.start()
    except Exception as error:    # the API is still useful without the viewer
        logger.warning("3D viewer did not start on port %d (%s); serving without it", port, error)
        return None
    return viewer


def serve_command(args: argparse.Namespace) -> int:
    """Run the service until Ctrl-C / SIGTERM; 0 on a clean stop, 2 on bad arguments, 1 if it cannot bind."""
    try:
        speed = parse_speed(str(args.speed))
    except ValueError as error:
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
        service = SimulationService(scenario, speed=speed, paused=bool(args.paused),
                                    store_dir=getattr(args, "scenario_store", None))
    except (FieldError, OSError) as error:
        return _fail(f"bad --scenario {args.scenario!r}: {error}")

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import uvicorn

    stop_requested = False
    server: uvicorn.Server | None = None

    def request_stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stop_requested
        stop_requested = True
        if server is not None:
            server.should_exit = True

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    viewer = None
    exit_code = 0
    try:
        if args.viewer_port:
            viewer = start_viewer(service, args.host, args.viewer_port)
        app = create_app(service, viewer_port=getattr(viewer, "port", None) if viewer is not None else None)
        config = uvicorn.Config(app, host=args.host, port=args.port, log_level="info", lifespan="off",
                                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
        server = uvicorn.Server(config)
        service.start_runner()
        logger.info("serving %s on http://%s:%d (speed %s, %s)", scenario.name, args.host, args.port,
                    "max" if speed is None else f"{speed:g}", "paused" if args.paused else "running")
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
        service.stop_runner()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    logger.info("stopped")
    return exit_code
