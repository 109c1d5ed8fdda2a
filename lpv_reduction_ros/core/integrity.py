"""Content hash and HMAC signature of documents (the optional top-level field ``integrity``).

A document's *content* is the document without its ``integrity`` field, serialised canonically
(sorted keys, no spaces, ASCII, floats by ``repr``); parsing a document and serialising it again
gives the same content text, so a reader can check what a writer hashed::

    "integrity": {"sha256": "<hex of sha256(content)>",
                  "hmac_sha256": "<hex of HMAC-SHA256(key, content)>"}     # optional

Every document written by :mod:`lpv_reduction_ros.core.document` carries ``sha256``; a reader
rejects a document whose hash does not match (corruption, a hand edit that kept the old hash).
The signature is added by :func:`sign_document` with a shared key; the controller node requires
and checks it when it is given a key file. Without DDS security (not built into these wheels)
this is what tells a controller from the configured producer apart from anyone else's
(docs/reliability.md).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
from pathlib import Path
from typing import Any

from .errors import DocumentError

__all__ = ["INTEGRITY_FIELD", "content_text", "content_sha256", "with_integrity", "check_integrity",
           "sign_document", "read_key_file", "MIN_KEY_BYTES"]

INTEGRITY_FIELD = "integrity"
MIN_KEY_BYTES = 16
_HEX64 = re.compile(r"[0-9a-f]{64}")


def content_text(data: dict) -> str:
    """The canonical text of ``data`` without its ``integrity`` field."""
    content = {k: v for k, v in data.items() if k != INTEGRITY_FIELD}
    return json.dumps(content, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def content_sha256(data: dict) -> str:
    """sha256 (hex) of :func:`content_text`."""
    return hashlib.sha256(content_text(data).encode("ascii")).hexdigest()


def _hmac(key: bytes, content: str) -> str:
    return hmac.new(key, content.encode("ascii"), hashlib.sha256).hexdigest()


def with_integrity(data: dict, *, key: bytes | None = None) -> dict:
    """``data`` with its ``integrity`` field (sha256, and the HMAC when ``key`` is given)."""
    content = content_text(data)
    block = {"sha256": hashlib.sha256(content.encode("ascii")).hexdigest()}
    if key is not None:
        block["hmac_sha256"] = _hmac(key, content)
    return {**{k: v for k, v in data.items() if k != INTEGRITY_FIELD}, INTEGRITY_FIELD: block}


def check_integrity(data: dict, *, key: bytes | None = None) -> str:
    """Check the ``integrity`` field of a parsed document; return the content sha256 (hex).

    Without the field the hash is computed (documents written before it existed stay readable),
    unless ``key`` is given: then the field and a valid signature are required.

    Raises
    ------
    DocumentError
        ``integrity`` malformed, its sha256 not that of the content, or (with ``key``) the
        signature missing or wrong.
    """
    content = content_text(data)
    digest = hashlib.sha256(content.encode("ascii")).hexdigest()
    block = data.get(INTEGRITY_FIELD)
    if block is None:
        if key is not None:
            raise DocumentError("integrity: missing; this reader requires documents signed with its key")
        return digest
    if not isinstance(block, dict):
        raise DocumentError(f"integrity: expected a JSON object, got {type(block).__name__}")
    unknown = sorted(set(block) - {"sha256", "hmac_sha256"})
    if unknown:
        raise DocumentError(f"integrity: unknown entries {unknown}")
    stated = block.get("sha256")
    if not isinstance(stated, str) or not _HEX64.fullmatch(stated):
        raise DocumentError("integrity.sha256: expected 64 lower-case hex digits")
    if not hmac.compare_digest(stated, digest):
        raise DocumentError("integrity.sha256: does not match the document's content (corrupted, or edited "
                            "without removing the old hash)")
    if key is not None:
        signature = block.get("hmac_sha256")
        if not isinstance(signature, str) or not _HEX64.fullmatch(signature):
            raise DocumentError("integrity.hmac_sha256: missing or malformed; this reader requires a signature")
        if not hmac.compare_digest(signature, _hmac(key, content)):
            raise DocumentError("integrity.hmac_sha256: the signature does not match (another key, or the "
                                "content was changed)")
    elif "hmac_sha256" in block and not (isinstance(block["hmac_sha256"], str)
                                         and _HEX64.fullmatch(block["hmac_sha256"])):
        raise DocumentError("integrity.hmac_sha256: expected 64 lower-case hex digits")
    return digest


def sign_document(text: str, key: bytes) -> str:
    """The document ``text`` with its ``integrity`` field signed by ``key`` (JSON text).

    The document is validated first (:func:`~lpv_reduction_ros.core.document.loads_system`), so
    only a valid document is ever signed.
    """
    from .document import loads_system
    from .document_limits import parse_strict_json

    loads_system(text)
    data: Any = parse_strict_json(text)
    return json.dumps(with_integrity(data, key=key), indent=1, allow_nan=False)


def read_key_file(path: str | os.PathLike) -> bytes:
    """The HMAC key in ``path`` (its bytes without surrounding white space, at least 16 bytes).

    Raises
    ------
    DocumentError
        The file is missing, unreadable, or the key is shorter than :data:`MIN_KEY_BYTES`.
    """
    try:
        key = Path(path).read_bytes().strip()
    except OSError as exc:
        raise DocumentError(f"key file {path}: cannot be read ({exc.strerror or exc})") from None
    if len(key) < MIN_KEY_BYTES:
        raise DocumentError(f"key file {path}: the key has {len(key)} bytes, at least {MIN_KEY_BYTES} are needed")
    return key
