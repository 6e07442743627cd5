"""One colour per drone, shared by the plots and the Foxglove scene: drone i looks the same in both.

Matplotlib's tab10 and tab20 tables are copied here (8-bit sRGB, as matplotlib defines them)
so the episode writer can colour its scene without importing matplotlib; their greys are left
out, since grey means "landed" in the plots. Beyond 18 drones, evenly spaced hues.
"""

from __future__ import annotations

import colorsys

import numpy as np

from flockctl.types import FloatArray

# matplotlib's "tab10" and "tab20" colormaps, in order.
TAB10: tuple[int, ...] = (
    0x1F77B4,
    0xFF7F0E,
    0x2CA02C,
    0xD62728,
    0x9467BD,
    0x8C564B,
    0xE377C2,
    0x7F7F7F,
    0xBCBD22,
    0x17BECF,
)
TAB20: tuple[int, ...] = (
    0x1F77B4,
    0xAEC7E8,
    0xFF7F0E,
    0xFFBB78,
    0x2CA02C,
    0x98DF8A,
    0xD62728,
    0xFF9896,
    0x9467BD,
    0xC5B0D5,
    0x8C564B,
    0xC49C94,
    0xE377C2,
    0xF7B6D2,
    0x7F7F7F,
    0xC7C7C7,
    0xBCBD22,
    0xDBDB8D,
    0x17BECF,
    0x9EDAE5,
)
_GREYS = {0x7F7F7F, 0xC7C7C7}

# Saturation and value of the hue ramp: vivid but not neon, never grey.
_RAMP_SATURATION = 0.75
_RAMP_VALUE = 0.9


def _rgba(table: tuple[int, ...]) -> FloatArray:
    """(k, 4) RGBA in [0, 1] of 0xRRGGBB entries, greys dropped, opaque."""
    rows = [((c >> 16) / 255, ((c >> 8) & 0xFF) / 255, (c & 0xFF) / 255, 1.0) for c in table]
    return np.array([r for r, c in zip(rows, table, strict=True) if c not in _GREYS])


_TABLES = (_rgba(TAB10), _rgba(TAB20))  # 9 and 18 colours


def drone_colors(n: int) -> FloatArray:
    """(n, 4) RGBA, one distinct colour per drone, never grey (grey means landed).

    tab10 up to 9 drones, tab20 up to 18 (their greys left out), a hue ramp beyond.
    """
    for table in _TABLES:
        if n <= len(table):
            return table[:n].copy()
    ramp = [colorsys.hsv_to_rgb(k / n, _RAMP_SATURATION, _RAMP_VALUE) for k in range(n)]
    return np.array([(r, g, b, 1.0) for r, g, b in ramp])
