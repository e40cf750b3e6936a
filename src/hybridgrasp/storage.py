"""Where logs and datasets are read from: a local path, or a URL fsspec opens (``s3://``, ``gs://``,
``https://``, ``hf://``, ``memory://``, …), globs included where the filesystem lists.

A URL is read as a stream (fsspec's read-ahead buffer), never downloaded first; fsspec and the driver for
the URL's scheme (``aiohttp`` for HTTP, ``s3fs``, ``gcsfs``, ``huggingface_hub``) are optional: the
``remote`` extra holds fsspec and aiohttp.
"""

from __future__ import annotations

import glob as _glob
from pathlib import Path

from hybridgrasp.errors import UserError

GLOB_CHARS = "*?["


def is_url(location: str | Path) -> bool:
    return "://" in str(location)


def _fsspec():
    try:
        import fsspec
    except ImportError:
        raise UserError("reading a URL needs fsspec: pip install -e '.[remote]'") from None
    return fsspec


def filesystem(url: str):
    """The fsspec filesystem of ``url`` and the path within it; a one-line error for an unknown scheme or a
    missing driver."""
    fsspec = _fsspec()
    try:
        return fsspec.core.url_to_fs(url)
    except (ImportError, ValueError) as exc:
        raise UserError(f"cannot open {url}: {str(exc).splitlines()[0]}") from None


def _unstrip(fs, path: str) -> str:
    """A path fsspec listed, as a URL again."""
    return path if "://" in path else fs.unstrip_protocol(path)


def expand(locations) -> list[str]:
    """Each location as itself, a glob expanded (in sorted order); a glob that matches nothing is an error."""
    out = []
    for location in [locations] if isinstance(locations, (str, Path)) else locations:
        text = str(location)
        if not any(c in text for c in GLOB_CHARS):
            out.append(text)
            continue
        if is_url(text):
            fs, path = filesystem(text)
            matches = [_unstrip(fs, p) for p in sorted(fs.glob(path))]
        else:
            matches = sorted(_glob.glob(text))
        if not matches:
            raise UserError(f"{text} matches nothing")
        out += matches
    return out


def open_binary(location: str | Path):
    """The location opened for reading bytes (a stream for a URL); one-line errors for what is not there."""
    if not is_url(location):
        return open(location, "rb")
    fs, path = filesystem(str(location))
    try:
        return fs.open(path, "rb")
    except FileNotFoundError as exc:
        if (cause := connection_cause(exc)) is not None:  # fsspec's HTTP reports a refused connection so
            raise UserError(f"cannot reach {location}: {cause}") from None
        raise UserError(f"{location} does not exist") from None
    except IsADirectoryError:
        raise UserError(f"{location} is a directory, not a file") from None
    except OSError as exc:
        raise UserError(f"cannot open {location}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") \
            from None


def connection_cause(exc: BaseException) -> str | None:
    """Why a URL could not be reached, where the error that says "not found" was caused by the network (a refused
    connection, an unknown host, a time-out); None where it really was not there."""
    seen = exc.__cause__ or exc.__context__
    while seen is not None:
        if isinstance(seen, ConnectionRefusedError):
            return "the connection was refused (is a server listening there?)"
        if isinstance(seen, TimeoutError):
            return "the connection timed out"
        text = type(seen).__name__
        if "ClientConnector" in text or "DNS" in text or "gaierror" in text:
            inner = seen.__cause__ or getattr(seen, "os_error", None)
            if isinstance(inner, ConnectionRefusedError) or "refused" in str(seen).lower():
                return "the connection was refused (is a server listening there?)"
            return f"the host cannot be reached ({str(seen).splitlines()[0]})"
        seen = seen.__cause__ or seen.__context__
    return None


def size(location: str | Path) -> int:
    if not is_url(location):
        return Path(location).stat().st_size
    fs, path = filesystem(str(location))
    return int(fs.size(path))


def name(location: str | Path) -> str:
    """The last part of a path or URL (a log's file name)."""
    return str(location).rstrip("/").rsplit("/", 1)[-1]


def list_files(folder: str | Path, pattern: str) -> list[str]:
    """The files in ``folder`` matching ``pattern``, sorted: a local folder or a URL's."""
    if not is_url(folder):
        return [str(p) for p in sorted(Path(folder).glob(pattern))]
    fs, path = filesystem(str(folder))
    return [_unstrip(fs, p) for p in sorted(fs.glob(f"{path.rstrip('/')}/{pattern}"))]
