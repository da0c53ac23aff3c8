"""The bus messages: the contract version every payload carries in
``"v"`` (``bus::messages::VERSION``), JSON encoding that reads back to the
same float bits as serde_json, and the refusal that names a field."""

from __future__ import annotations

import json
from typing import Any, Mapping

#: The version every message carries in ``"v"``.
VERSION = 1

#: The bus contract this kit speaks: the ``"v"`` of its messages.
CONTRACT_VERSION = VERSION


class FieldError(Exception):
    """A request the plant refuses: the field at fault and why."""

    def __init__(self, field_name: str, reason: str) -> None:
        super().__init__(f"{field_name}: {reason}")
        self.field = field_name
        self.reason = reason

def encode(message: Mapping[str, Any]) -> bytes:
    """A message as JSON with ``"v": 1``. Python writes every float so that
    it reads back to the same bits, as serde_json does; non-finite numbers
    (which JSON cannot carry) raise ``ValueError``."""
    return json.dumps({"v": VERSION, **message}, allow_nan=False, separators=(",", ":")).encode()


def decode(payload: bytes) -> dict[str, Any]:
    """A message: a JSON object with ``"v": 1``; ``ValueError`` otherwise."""
    message = json.loads(payload)
    if not isinstance(message, dict):
        raise ValueError("not a JSON object")
    if "v" not in message:
        raise ValueError("payload has no version field `v`")
    if message["v"] != VERSION or isinstance(message["v"], bool):
        raise ValueError(f"payload has version {message['v']}, this side speaks {VERSION}")
    return message
