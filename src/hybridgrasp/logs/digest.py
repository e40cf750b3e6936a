"""``hybridgrasp logs info --digest``: per topic, a SHA-256 of every message's log time and payload, in file order.

Two logs with equal digests hold the same messages: what a change of backend, worker count or code must
leave alone (the same seed gives the same scene, depth and outcome). Metadata (the command's config) is not
part of it."""

from __future__ import annotations

import hashlib
from pathlib import Path


def topic_digests(path: str | Path) -> dict[str, dict]:
    """``{topic: {"messages": n, "sha256": hex}}`` over (log time, payload) of each message, in file order."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from hybridgrasp.errors import UserError
    from hybridgrasp.logs.reader import _check_magic
    from hybridgrasp.storage import open_binary

    _check_magic(path)
    hashes: dict[str, list] = {}
    try:
        with open_binary(path) as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                entry = hashes.setdefault(channel.topic, [hashlib.sha256(), 0])
                entry[0].update(message.log_time.to_bytes(8, "little"))
                entry[0].update(message.data)
                entry[1] += 1
    except (McapError, ValueError, EOFError) as exc:
        raise UserError(f"cannot read {path} to the end ({type(exc).__name__}: {exc}); digests need a whole log") \
            from None
    return {topic: {"messages": n, "sha256": h.hexdigest()} for topic, (h, n) in sorted(hashes.items())}


def digests(paths) -> tuple[dict, str]:
    """``logs info --digest``: each file's topic digests, as JSON and as text."""
    from hybridgrasp.storage import expand

    result = {str(p): topic_digests(p) for p in expand(paths)}
    lines = []
    for path, topics in result.items():
        lines.append(path)
        lines += [f"  {topic:<30} {d['messages']:6d}  {d['sha256'][:16]}" for topic, d in topics.items()]
    return {"files": result}, "\n".join(lines)
