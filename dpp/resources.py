"""The files dpp ships inside its package (found with importlib.resources, so they are
there in an installed wheel as in the checkout): the hand-tuned thresholds the live
controller applies by default, an example simulator configuration, three example
workspaces with obstacles (beam, door, window) and the example ROS 2 topic map. ``fixtures/`` in
the checkout links to these same files."""

from __future__ import annotations

import contextlib
from importlib import resources
from pathlib import Path
from typing import Iterator

HAND_TUNED = "thresholds_hand_tuned.json"
SIM_EXAMPLE = "sim_example.toml"
WORKSPACES = {name: f"workspace_{name}.toml" for name in ("beam", "door", "window")}  # example obstacles
ROS2_MAP = "ros2_map.toml"  # the topic map of the bags dpp export ros2 writes (dpp ingest --map)


def default_file(name: str):
    """The packaged file ``name`` of dpp/defaults as an importlib.resources Traversable."""
    return resources.files("dpp.defaults").joinpath(name)


def default_text(name: str) -> str:
    """The text of the packaged file ``name``."""
    return default_file(name).read_text(encoding="utf-8")


@contextlib.contextmanager
def default_path(name: str) -> Iterator[Path]:
    """A real file system path of the packaged file ``name`` while the context is open
    (a temporary copy only when the package is not on the file system, e.g. zipped)."""
    with resources.as_file(default_file(name)) as p:
        yield Path(p)


__all__ = ["HAND_TUNED", "ROS2_MAP", "SIM_EXAMPLE", "default_file", "default_text", "default_path"]
