"""The one exception type that user-facing commands turn into a one-line message."""

from __future__ import annotations

import unicodedata


class StructPriorError(ValueError):
    """Bad input (URDF, prior file, checkpoint, option): the message names the problem and the fix."""


def printable(text: str, limit: int = 2000) -> str:
    """``text`` safe for a terminal line: control characters (newlines, ESC, …) escaped, length capped.

    Names in messages come from untrusted files; a raw ESC or newline could rewrite the terminal
    or forge a second message line.
    """
    out = "".join(
        c if not unicodedata.category(c).startswith("C") else c.encode("unicode_escape").decode("ascii")
        for c in text
    )
    return out if len(out) <= limit else out[: limit - 1] + "…"
