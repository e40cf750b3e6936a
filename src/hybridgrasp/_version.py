"""The package version, in a module of its own so that every layer may read it."""

__version__ = "0.1.0"

NUMERIC_LIBRARIES = ("numpy", "pybullet", "opencv-python-headless", "opencv-python", "torch")
"""The installed libraries whose release can move a number: the physics, the image operations, the arithmetic."""


def library_versions() -> dict[str, str]:
    """Python's and NUMERIC_LIBRARIES' installed versions (those installed), read from their metadata without
    importing them: what a log and a checkpoint record beside their seed, since the same seed on another release
    may not give the same bits (experiments/NOTEBOOK.md, "Is a run reproducible?")."""
    import platform
    from importlib import metadata

    versions = {"python": platform.python_version()}
    for name in NUMERIC_LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return versions


def version_differences(recorded: dict[str, str] | None, now: dict[str, str] | None = None) -> list[str]:
    """'name A -> B' for each library whose ``recorded`` version is not the installed one (none recorded: [])."""
    now = library_versions() if now is None else now
    return [f"{k} {v} -> {now.get(k, 'none')}" for k, v in sorted((recorded or {}).items()) if now.get(k) != v]
