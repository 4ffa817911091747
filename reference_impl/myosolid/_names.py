"""Names in other formats' namespaces, in one place: USD prim names, Abaqus sets, model and group names.

Two rules. :func:`prim_name` is injective and reversible (spec ``#usd-names``): a solid's prim never meets
another solid's, whatever their ids. :func:`identifier` is for names that only need to be valid (a muscle's
name as a root prim or a model name, a fibre group's as a set): ASCII letters, digits and ``_`` kept, anything
else ``_``, and a prefix when it does not start with a letter.
"""

from __future__ import annotations

from ._errors import MyosolidError

__all__ = ["prim_name", "solid_id_of", "identifier"]


def identifier(name: object, *, prefix: str = "n_", fallback: str = "unnamed") -> str:
    """A valid identifier (USD, Abaqus, MJCF) made from ``name``; not injective (see :func:`prim_name`).

    >>> [identifier(x) for x in ("soleus", "right soleus", "1st", "", None, "musculus_é")]
    ['soleus', 'right_soleus', 'n_1st', 'unnamed', 'unnamed', 'musculus__']
    """
    text = "" if name is None else str(name)
    out = "".join(c if _alnum(c) or c == "_" else "_" for c in text) or fallback
    return out if out[0].isascii() and out[0].isalpha() else prefix + out


def _alnum(c: str) -> bool:
    return c.isascii() and c.isalnum()


def prim_name(solid_id: str) -> str:
    """The USD prim name of a solid id (spec ``#usd-names``): an ASCII identifier, injective and reversible.

    ASCII letters and digits are kept (a leading digit is escaped); ``_`` is kept between two of them; every
    other character ``c`` becomes ``__`` + the lower-case hex code point of ``c`` + ``_``. Ids that are plain
    identifiers (``posterior``, ``marginal_2_1``) keep their name; ``part-a`` is ``part__2d_a`` and
    ``part_a`` stays ``part_a``. :func:`solid_id_of` reverses it.

    >>> [prim_name(i) for i in ("part_a", "part-a", "part.a", "1st", "a__b")]
    ['part_a', 'part__2d_a', 'part__2e_a', '__31_st', 'a__5f___5f_b']
    """
    if not isinstance(solid_id, str) or not solid_id:
        raise MyosolidError(f"solid id {solid_id!r}: need a non-empty string to name its USD prim",
                            code="USD_PRIM_NAME")
    out = []
    for i, c in enumerate(solid_id):
        keep = _alnum(c) and not (i == 0 and c.isdigit())
        if c == "_" and 0 < i < len(solid_id) - 1 and _alnum(solid_id[i - 1]) and _alnum(solid_id[i + 1]):
            keep = True
        out.append(c if keep else f"__{ord(c):x}_")
    return "".join(out)


def solid_id_of(name: str) -> str:
    """The solid id a prim name was made from by :func:`prim_name` (its inverse); ``USD_PRIM_NAME`` for a name
    :func:`prim_name` cannot have made."""
    out, i = [], 0
    while i < len(name):
        if name.startswith("__", i):
            end = name.find("_", i + 2)
            digits = name[i + 2:end] if end > 0 else ""
            if not digits or len(digits) > 6 or any(c not in "0123456789abcdef" for c in digits) \
                    or int(digits, 16) > 0x10FFFF:
                raise MyosolidError(f"prim name {name!r}: {name[i:i + 12]!r} is no __HEX_ escape",
                                    code="USD_PRIM_NAME")
            out.append(chr(int(digits, 16)))
            i = end + 1
        else:
            out.append(name[i])
            i += 1
    return "".join(out)
