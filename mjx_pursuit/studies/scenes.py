"""Scenes the studies edit by hand, to test what the builder does not make."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

CYLINDER = '<geom name="obstacle{k}" size="0.1 0.1" type="cylinder"'
BOX = '<geom name="obstacle{k}" size="0.1 0.05 0.1" type="box"'


def box_scene(path: str | Path, obstacles: Iterable[int] = (0, 1, 2)) -> Path:
    """Write the default scene with each obstacle in `obstacles` a box of half sides
    0.1 x 0.05 (the default cylinder's radius along x) instead of a cylinder, by editing
    the builder's XML; returns `path`."""
    from mjx_pursuit.scene.builder import build_xml

    xml = build_xml()
    for k in obstacles:
        if CYLINDER.format(k=k) not in xml:
            raise ValueError(f"the builder's default scene has no cylinder obstacle{k} of radius 0.1 to edit")
        xml = xml.replace(CYLINDER.format(k=k), BOX.format(k=k))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(xml)
    return path
