"""Locate bundled resources (worlds, icons) without importing Qt."""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def resources_dir() -> Path:
    """The folder holding ``worlds/`` and the other bundled data.

    The repository keeps it at top level (``resources/``); an installed wheel
    carries it as ``irmap_gui/_data``.
    """
    for candidate in (_PKG / "_data", _PKG.parent / "resources"):
        if (candidate / "worlds").is_dir():
            return candidate
    raise FileNotFoundError(
        "irmap resources not found: expected resources/worlds beside the package"
    )


def world_path(name: str) -> Path:
    """Path of a bundled world file by name (``lecture_room``) or a file path."""
    p = Path(name)
    if p.suffix and p.exists():
        return p
    candidate = resources_dir() / "worlds" / f"{name}.json"
    if not candidate.exists():
        known = sorted(f.stem for f in (resources_dir() / "worlds").glob("*.json"))
        raise FileNotFoundError(f"unknown world {name!r}; bundled worlds: {', '.join(known)}")
    return candidate
