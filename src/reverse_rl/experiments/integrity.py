"""The checksums run files carry, and their checks (no JAX: checked before anything runs).

Every ``.msgpack`` file of a run has a JSON sidecar beside it (``latest.json``
beside ``latest.msgpack``) that records the sha256 of the msgpack's bytes
(``"sha256"``) and is sealed by a checksum of its own content (``"checksum"``,
the sha256 of the rest of the JSON, keys sorted, no spaces). The msgpack is
written first and the sidecar after it, each atomically, so a pair whose
checksums agree is a complete write and any flipped byte in either file is
caught. ``config.json`` is sealed the same way. Sidecars written before
checksums existed (format 1, neither key) are read unchecked.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from reverse_rl.errors import UsageError

CHECKSUM = "checksum"
"""The key of a JSON file's checksum of its own content."""
DATA_SHA256 = "sha256"
"""The key of a sidecar's sha256 of the file it describes."""


class DamagedFile(UsageError):
    """A run file whose bytes are not the ones written; the message names it."""


def sha256(data: bytes) -> str:
    """The sha256 of ``data``, as hex."""
    return hashlib.sha256(data).hexdigest()


def _content_sha256(data: Mapping[str, Any]) -> str:
    rest = {k: v for k, v in data.items() if k != CHECKSUM}
    return sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode())


def seal(data: Mapping[str, Any], described: bytes | None = None) -> dict[str, Any]:
    """``data`` with its checksum (and the sha256 of ``described``, the bytes of the file
    it describes, where given), ready to be written as JSON."""
    out = dict(data)
    if described is not None:
        out[DATA_SHA256] = sha256(described)
    out[CHECKSUM] = _content_sha256(out)
    return out


def is_sealed(data: Mapping[str, Any]) -> bool:
    """Whether ``data`` was written with checksums (else: before they existed)."""
    return CHECKSUM in data or DATA_SHA256 in data


def check_sealed(data: Mapping[str, Any], path: Path) -> None:
    """:class:`DamagedFile` unless the JSON ``data`` read from ``path`` is what was
    written (or predates checksums)."""
    if not is_sealed(data):
        return
    if data.get(CHECKSUM) != _content_sha256(data):
        raise DamagedFile(f"{path} is damaged: its content does not match its checksum")


def read_sealed(path: Path, what: str) -> dict[str, Any]:
    """The JSON object in ``path``, its checksum checked; :class:`UsageError` in one line
    naming ``what`` and the file when it is missing, unreadable or damaged."""
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise UsageError(f"{what} not found: {path}") from None
    except (OSError, ValueError) as exc:
        reason = _first_line(exc)
        raise DamagedFile(f"{path} is damaged: cannot read it as JSON ({reason})") from None
    if not isinstance(data, dict):
        raise DamagedFile(f"{path} is damaged: not a JSON object")
    check_sealed(data, path)
    return data


def check_described(
    data: bytes, path: Path, sidecar: Mapping[str, Any], sidecar_path: Path
) -> None:
    """:class:`DamagedFile` unless ``data``, the bytes of ``path``, have the sha256 its
    (checked) sidecar records; nothing to check for a sidecar without one."""
    if not is_sealed(sidecar):
        return
    if DATA_SHA256 not in sidecar:
        raise DamagedFile(f"{sidecar_path} is damaged: it records no sha256 of {path.name}")
    if sha256(data) != sidecar[DATA_SHA256]:
        raise DamagedFile(
            f"{path} is damaged or incomplete: its sha256 differs from the one in "
            f"{sidecar_path.name}"
        )


def _first_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return text or type(exc).__name__
