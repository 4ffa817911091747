"""Format versions, extensions and migrations: what every reader and writer of documents shares.

The validator (``_validate``) and the document layer (``_document``) both need these, so they live below
both: a document of an older version is migrated here, on every entry point, before anything else reads it.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

__all__ = ["FORMAT_VERSION", "SUPPORTED_EXTENSIONS", "MIGRATIONS", "migrate", "parse_version"]

FORMAT_VERSION = "1.0"
SPEC_REVISION = "1.0.2"   # the revision of spec/1.0 this reader follows (a patch: documents still say 1.0)
SUPPORTED_EXTENSIONS: frozenset[str] = frozenset()

# Upgrades from older versions: {"MAJOR.MINOR": function(doc) -> doc of the next version}. Each works
# on a copy. Format 1.0 is the first released version, so none is registered yet.
MIGRATIONS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {}


def parse_version(s: object) -> tuple[int, int] | None:
    """``"MAJOR.MINOR"`` as a pair of ints, or None when it is not one (at most 21 characters)."""
    if isinstance(s, str) and len(s) <= 21:
        parts = s.split(".")
        if len(parts) == 2 and all(p.isdigit() for p in parts):
            return int(parts[0]), int(parts[1])
    return None


def migrate(doc: dict) -> dict:
    """Bring a document of an older version to the current one; never mutates its input.

    Every entry point (``load``, the validators, ``from_document`` through them) calls this, so an
    upgrade registered in ``MIGRATIONS`` applies everywhere. A document of the current (or a newer
    minor) version is returned as it is.
    """
    version = doc.get("format_version")
    while version in MIGRATIONS:
        doc = MIGRATIONS[version](copy.deepcopy(doc))
        version = doc.get("format_version")
    return doc
