"""PyBullet, imported and connected without its C-level banners.

pybullet prints ``pybullet build time: …`` when it is imported and ``argv[0]=`` when a client
connects, from C, to file descriptor 2 (not through ``sys.stderr``, so Python cannot redirect
them): they opened every command's output and log, and interleaved with ``--help``. Both are
swallowed here, only around the import and the connect; what pybullet says later (warnings while
loading a URDF, errors) still shows.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_output() -> Iterator[None]:
    """Send what C code writes to fd 1 and 2 to /dev/null for the duration (Python's buffers are
    flushed first, so nothing of ours is lost or reordered)."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
        yield
    finally:
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)


with quiet_output():
    import pybullet
    from pybullet_utils import bullet_client


def connect() -> bullet_client.BulletClient:
    """A DIRECT-mode (headless) client."""
    with quiet_output():
        return bullet_client.BulletClient(connection_mode=pybullet.DIRECT)


__all__ = ["bullet_client", "connect", "pybullet", "quiet_output"]
