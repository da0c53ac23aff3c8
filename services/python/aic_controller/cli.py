"""The command line of a controller service: the bus flags of a plant
service (``aic_plant.argument_parser``) spelled the same, and
``serve``/``main`` that open a session, serve kinds, say ``ready`` and
serve until told to stop."""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import stat
import sys
import threading
from typing import Any, Iterable, Iterator, Mapping, Optional, Sequence

from aic_plant.service import open_session

from .laws import Law
from .service import ControllerService


def argument_parser(description: Optional[str] = None) -> argparse.ArgumentParser:
    """The flags of a controller service, spelled as a plant service's."""
    p = argparse.ArgumentParser(
        description=description or "An aic-cosim controller service in Python.",
        epilog="Prints `ready` on stdout once its keys are declared; serves until SIGINT or SIGTERM, "
        "or until its stdin closes when that is a pipe (whoever started it is gone).",
    )
    p.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--mode", default="peer", choices=["peer", "client", "router"], help="zenoh mode (default peer)")
    p.add_argument("--scouting", action="store_true", help="multicast scouting on (off by default)")
    p.add_argument("--prefix", default="aic", help="key prefix (default aic)")
    p.add_argument("--id", default="py-controller", help="controller service id (default py-controller)")
    p.add_argument("--capacity", type=int, default=None, help="runs at once; more are refused (default: no limit)")
    p.add_argument("--silence-s", type=float, default=30.0, help="end a run after this long without a sensor frame (default 30)")
    return p


def serve(
    kinds: Mapping[str, Law],
    *,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    mode: str = "peer",
    scouting: bool = False,
    prefix: str = "aic",
    controller_id: str = "py-controller",
    capacity: Optional[int] = None,
    silence_s: float = 30.0,
    until: Optional[threading.Event] = None,
) -> None:
    """Opens a session and serves ``kinds``; prints ``ready`` on stdout once
    started. Serves until ``until`` is set or, without one, until SIGINT,
    SIGTERM or the end of a piped stdin."""
    with _stop_signals(until) as stop:
        session = open_session(connect, listen, mode, scouting)
        try:
            service = ControllerService(session, kinds, controller_id, prefix, capacity, silence_s)
            with service:
                names = ", ".join(service.kinds)
                print(f"aic_controller: controller `{controller_id}` serving {names} on prefix `{prefix}`", file=sys.stderr, flush=True)
                print("ready", flush=True)
                # A timed wait: signal handlers run between the waits.
                while not stop.wait(0.5):
                    pass
        finally:
            session.close()


@contextlib.contextmanager
def _stop_signals(until: Optional[threading.Event]) -> Iterator[threading.Event]:
    """``until``, or an event set by SIGINT, SIGTERM or the end of a piped
    stdin, its handlers in place before anyone is told ``ready``."""
    if until is not None:
        yield until
        return
    stop = threading.Event()
    restore: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            restore[sig] = signal.signal(sig, lambda *_: stop.set())
    # Only a pipe: a terminal or /dev/null (a shell's background job) would
    # end the service at once, or on a stray Ctrl-D.
    if _is_pipe(sys.stdin):
        threading.Thread(target=_read_to_end, args=(sys.stdin, stop), name="aic-controller-stdin", daemon=True).start()
    try:
        yield stop
    finally:
        for sig, handler in restore.items():
            signal.signal(sig, handler)


def _is_pipe(stream: Any) -> bool:
    try:
        mode = os.fstat(stream.fileno()).st_mode
    except (AttributeError, OSError, ValueError):
        return False
    return stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)


def _read_to_end(stream: Any, stop: threading.Event) -> None:
    try:
        while stream.buffer.read1(65536) if hasattr(stream, "buffer") else stream.read(65536):
            pass
    except (OSError, ValueError):
        pass
    stop.set()


def main(kinds: Mapping[str, Law], argv: Optional[Sequence[str]] = None) -> None:
    """Serves ``kinds`` with the flags of ``argument_parser`` (``--help``)."""
    args = argument_parser().parse_args(argv)
    # The tracebacks of a law that raises, on stderr, unless the user set up logging.
    logging.basicConfig(format="%(name)s: %(levelname)s: %(message)s")
    serve(
        kinds,
        connect=args.connect,
        listen=args.listen,
        mode=args.mode,
        scouting=args.scouting,
        prefix=args.prefix,
        controller_id=args.id,
        capacity=args.capacity,
        silence_s=args.silence_s,
    )
