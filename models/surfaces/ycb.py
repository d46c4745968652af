"""The bundled YCB objects (data/ycb/, CC BY 4.0, B. Calli et al. 2015) as truth surfaces.

Each preset lays one scanned object on the table in W (metres) and names its benchmark window.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import palpate.data
from palpate.models.surfaces.base import _pair
from palpate.models.surfaces.mesh import MeshSurface


def ycb_dir() -> Path:
    """Folder of the bundled YCB meshes (``data/ycb/`` of the repository)."""
    return Path(palpate.data.__file__).resolve().parent / "ycb"


#: Default centre of the YCB objects in W [m]: nearer the base than the analytic surfaces' because
#: their tops are 65-72 mm high, where the reach shrinks (docs/arm.md).
YCB_CENTRE = (0.13, 0.0)


@dataclass(frozen=True)
class YcbPreset:
    """How a YCB object lies on the table and where its benchmark window is.

    ``window`` is relative to the placed object's bounding-box centre (x, y) [m]: it moves with
    ``centre``. Found by :meth:`MeshSurface.find_window` (30 deg, 3 mm smoothing) and rounded.
    """

    file: str
    rpy_deg: tuple[float, float, float]
    window: tuple[float, float, float, float]
    summary: str


YCB_PRESETS: dict[str, YcbPreset] = {
    "ycb_cracker_box": YcbPreset(
        "003_cracker_box.obj", (0.0, 90.0, 90.0), (-0.04, -0.04, 0.04, 0.04),
        "YCB 003 cracker box lying flat on its broad face (top 72 mm high, printed card "
        "bulging 1.5 mm), window 80 x 80 mm"),
    "ycb_soup_can": YcbPreset(
        "005_tomato_soup_can.obj", (90.0, 0.0, 0.0), (-0.012, -0.04, 0.012, 0.04),
        "YCB 005 tomato soup can lying on its side, axis along y (radius 34 mm, crest 68 mm "
        "high), window 24 x 80 mm across the crest"),
    "ycb_mustard_bottle": YcbPreset(
        "006_mustard_bottle.obj", (-90.0, 0.0, 0.0), (-0.012, -0.04, 0.022, 0.036),
        "YCB 006 mustard bottle lying on its broad side, length along y (top 66 mm high, "
        "relief 11 mm), window 34 x 76 mm"),
}


def _ycb_factory(key: str):
    preset = YCB_PRESETS[key]

    def factory(*, centre=YCB_CENTRE, window=None, scale=1.0, bottom=0.0,
                max_slope_deg=30.0) -> MeshSurface:
        cx, cy = _pair(centre, "centre", key)
        if window is None:
            u0, v0, u1, v1 = preset.window
            window = (cx + u0 * scale, cy + v0 * scale, cx + u1 * scale, cy + v1 * scale)
        return MeshSurface(ycb_dir() / preset.file, name=key, rpy_deg=preset.rpy_deg,
                           scale=scale, centre=(cx, cy), bottom=bottom, window=window,
                           max_slope_deg=max_slope_deg)

    factory.__doc__ = preset.summary
    factory.__name__ = key
    return factory

