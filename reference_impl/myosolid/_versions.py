"""Format versions, extensions and migrations: what every reader and writer of documents shares.

The validator (``_validate``) and the document layer (``_document``) both need these, so they live below
both: a document of an older version is migrated here, on every entry point, before anything else reads it.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

__all__ = ["FORMAT_VERSION", "BASE_VERSION", "LINKS_VERSION", "SUPPORTED_EXTENSIONS", "MIGRATIONS", "migrate",
           "parse_version"]

FORMAT_VERSION = "1.1"    # the newest version this reader reads (spec/1.1)
SPEC_REVISION = "1.1.0"   # the revision of spec/1.1 this reader follows (a patch would not change documents)
BASE_VERSION = "1.0"      # writers write 1.0 where a document uses nothing newer, so 1.0 readers stay clean
LINKS_VERSION = "1.1"     # the version that added ``links`` (solids joined at common points)
SUPPORTED_EXTENSIONS: frozenset[str] = frozenset()



def _to_1_1(doc: dict[str, Any]) -> dict[str, Any]:
    """1.0 -> 1.1: 1.1 only adds the optional ``links`` member, so a 1.0 document is a 1.1 document as it
    is; the version is raised (``min_reader_version`` stays: a 1.0 reader still reads it)."""
    doc["format_version"] = "1.1"
    return doc


# Upgrades from older versions: {"MAJOR.MINOR": function(doc) -> doc of the next version}. Each works
# on a copy (``migrate`` passes one).
MIGRATIONS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {"1.0": _to_1_1}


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
