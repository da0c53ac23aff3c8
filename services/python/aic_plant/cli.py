"""The command line of a plant service: the flags ``aic plant`` has, and
``serve``/``main`` that open a session and serve models until Ctrl-C."""

from __future__ import annotations

import argparse
import sys
import threading
from typing import Iterable, Optional, Sequence

from .model import Model
from .service import PlantService, open_session


def argument_parser(description: Optional[str] = None) -> argparse.ArgumentParser:
    """The flags of a plant service, as ``aic plant`` spells them."""
    p = argparse.ArgumentParser(description=description or "An aic-cosim plant service in Python.")
    p.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--mode", default="peer", choices=["peer", "client", "router"], help="zenoh mode (default peer)")
    p.add_argument("--scouting", action="store_true", help="multicast scouting on (off by default)")
    p.add_argument("--prefix", default="aic", help="key prefix (default aic)")
    p.add_argument("--id", default="py-plant", help="plant service id (default py-plant)")
    p.add_argument("--capacity", type=int, default=None, help="runs at once; more are refused (default: no limit)")
    p.add_argument("--command-timeout-ms", type=int, default=500, help="lockstep: wait this long for a command (default 500)")
    p.add_argument("--max-missing", type=int, default=3, help="fail a run after this many missing commands in a row (default 3)")
    return p


def serve(
    models: Iterable[Model],
    *,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    mode: str = "peer",
    scouting: bool = False,
    prefix: str = "aic",
    plant_id: str = "py-plant",
    capacity: Optional[int] = None,
    command_timeout_s: float = 0.5,
    max_missing: int = 3,
    until: Optional[threading.Event] = None,
) -> None:
    """Opens a session and serves ``models`` until ``until`` is set, or Ctrl-C."""
    session = open_session(connect, listen, mode, scouting)
    try:
        service = PlantService(session, models, plant_id, prefix, capacity, command_timeout_s, max_missing)
        with service:
            names = ", ".join(service.models)
            print(f"aic_plant: plant `{plant_id}` serving {names} on prefix `{prefix}`", file=sys.stderr, flush=True)
            try:
                (until or threading.Event()).wait()
            except KeyboardInterrupt:
                pass
    finally:
        session.close()


def main(models: Iterable[Model], argv: Optional[Sequence[str]] = None) -> None:
    """Serves ``models`` with the flags of ``argument_parser`` (``--help``)."""
    args = argument_parser().parse_args(argv)
    serve(
        models,
        connect=args.connect,
        listen=args.listen,
        mode=args.mode,
        scouting=args.scouting,
        prefix=args.prefix,
        plant_id=args.id,
        capacity=args.capacity,
        command_timeout_s=args.command_timeout_ms / 1000.0,
        max_missing=args.max_missing,
    )
