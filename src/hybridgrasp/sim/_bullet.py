"""PyBullet import and connection with its C-level chatter ('pybullet build time', 'argv[0]=') kept off
stdout, so that ``--json`` output stays machine-readable."""

from __future__ import annotations

import contextlib
import functools
import os
import sys


@contextlib.contextmanager
def quiet_stdout(fds: tuple[int, ...] = (1,)):
    """Discard what C code writes to the given file descriptors (stdout by default) for the duration."""
    sys.stdout.flush()
    sys.stderr.flush()
    null = os.open(os.devnull, os.O_WRONLY)
    saved = [os.dup(fd) for fd in fds]
    try:
        for fd in fds:
            os.dup2(null, fd)
        yield
    finally:
        for fd, old in zip(fds, saved, strict=True):
            os.dup2(old, fd)
            os.close(old)
        os.close(null)


with quiet_stdout((1, 2)):  # the build-time banner goes to stderr
    import pybullet as pb


class BulletClient:
    """One PyBullet physics server; ``client.fn(...)`` calls ``pybullet.fn(..., physicsClientId=id)``.

    Like pybullet_utils' BulletClient, but each bound function is made once and cached, which takes the
    attribute lookup off the hot loop (hundreds of calls per simulated grasp).
    """

    def __init__(self) -> None:
        with quiet_stdout():
            self._client = pb.connect(pb.DIRECT)

    def __getattr__(self, name: str):
        attr = getattr(pb, name)
        if callable(attr) and name != "error":
            attr = functools.partial(attr, physicsClientId=self._client)
            self.__dict__[name] = attr
        return attr

    def disconnect(self) -> None:
        if self._client >= 0:
            pb.disconnect(physicsClientId=self._client)
            self._client = -1


def pybullet_data_path() -> str:
    """Where the pybullet package keeps its bundled data (the built-in objects)."""
    import pybullet_data

    return pybullet_data.getDataPath()


def connect() -> BulletClient:
    """A new headless (DIRECT) PyBullet client."""
    return BulletClient()


__all__ = ["BulletClient", "connect", "pb", "pybullet_data_path"]
