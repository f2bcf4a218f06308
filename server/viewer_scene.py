"""Pure geometry and colour helpers of the 3D viewer (no viser, no service: numpy only).

Owns the priority-class palette, the aircraft / obstacle meshes, heading quaternions, circle and
trail line segments and the Phi heat-map colouring.  Everything here is a pure function of its
arguments so the viewer's look can be unit-tested without a browser or a server.

Scene convention: z up, ground plane z = 0, 1 scene unit = 1 length unit of the scenario.
"""

from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------------------- palette
# class 0 (emergency / faulty / obstacle: everyone avoids it) is red; classes 1.. get distinct,
# legible hues on a dark background; 5 and above share a neutral grey.
CLASS_COLORS: dict[int, tuple[int, int, int]] = {
    0: (235, 45, 45),      # red
    1: (60, 135, 255),     # blue
    2: (20, 200, 160),     # teal
    3: (255, 176, 0),      # amber
    4: (170, 105, 255),    # violet
}
HIGH_CLASS_COLOR = (150, 150, 150)       # class >= 5
LOS_COLOR = (255, 0, 255)                # loss of separation override (magenta)
OBSTACLE_COLOR = (165, 40, 40)           # static / moving obstacles (class 0, cylinders)
SELECT_COLOR = (255, 255, 255)           # selection ring
SENSING_COLOR = (0, 220, 255)            # sensing ring of the selected aircraft
THREAT_COLOR = (255, 210, 60)            # lines to the selected aircraft's close threat set
BOUNDARY_COLOR = (120, 170, 200)         # sector boundary
HOLDING_DIM = 0.55                       # arrived / holding aircraft are drawn dimmer

OBSTACLE_MODES = ("obstacle", "moving_obstacle")


def class_color(priority: int) -> tuple[int, int, int]:
    return CLASS_COLORS.get(int(priority), HIGH_CLASS_COLOR) if int(priority) >= 0 else HIGH_CLASS_COLOR


def class_colors(priority: np.ndarray, in_los: np.ndarray | None = None,
                 holding: np.ndarray | None = None) -> np.ndarray:
    """(M,3) uint8 colours: palette by class, LoS override, holding aircraft dimmed."""
    priority = np.asarray(priority, dtype=np.int64)
    table = np.array([CLASS_COLORS[c] for c in range(len(CLASS_COLORS))] + [HIGH_CLASS_COLOR], dtype=np.float64)
    index = np.clip(priority, 0, len(CLASS_COLORS))
    out = table[index]
    if holding is not None:
        out = np.where(np.asarray(holding, dtype=bool)[:, None], out * HOLDING_DIM, out)
    if in_los is not None:
        out = np.where(np.asarray(in_los, dtype=bool)[:, None], np.array(LOS_COLOR, dtype=np.float64), out)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def mesh_colors(srgb: np.ndarray) -> np.ndarray:
    """Colours for viser's batched meshes, which treat per-instance colours as linear RGB (the
    renderer then encodes to sRGB, which would wash the palette out): sRGB -> linear, uint8."""
    c = np.asarray(srgb, dtype=np.float64) / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.clip(np.rint(linear * 255.0), 0, 255).astype(np.uint8)


def legend_html() -> str:
    """The colour legend for the panel (swatches as inline-styled HTML)."""
    def swatch(rgb, text):
        return (f'<div style="display:flex;align-items:center;gap:6px;margin:1px 0">'
                f'<span style="display:inline-block;width:12px;height:12px;border-radius:2px;'
                f'background:rgb{tuple(rgb)}"></span><span>{text}</span></div>')

    rows = [swatch(CLASS_COLORS[0], "class 0 &mdash; emergency / faulty / obstacle"),
            swatch(CLASS_COLORS[1], "class 1 (highest right of way)"),
            swatch(CLASS_COLORS[2], "class 2"), swatch(CLASS_COLORS[3], "class 3"),
            swatch(CLASS_COLORS[4], "class 4"), swatch(HIGH_CLASS_COLOR, "class 5 and above"),
            swatch(LOS_COLOR, "loss of separation"),
            swatch(SENSING_COLOR, "selected: sensing ring"),
            swatch(THREAT_COLOR, "selected: close threats")]
    return '<div style="font-size:0.8em;line-height:1.25">' + "".join(rows) + \
        '<div style="opacity:0.7;margin-top:3px">dim = arrived / holding</div></div>'


# ---------------------------------------------------------------------------- meshes
def aircraft_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A flat delta-wing arrow pointing along +x, about 1.7 long and 1.6 wide, with a very low ridge
    (an almost flat symbol reads as the same colour from every viewing angle).  Scale it by the aircraft's display size."""
    vertices = np.array([
        [1.00, 0.00, 0.00],    # 0 nose
        [-0.70, 0.80, 0.00],   # 1 left wing tip
        [-0.40, 0.00, 0.00],   # 2 tail notch
        [-0.70, -0.80, 0.00],  # 3 right wing tip
        [-0.15, 0.00, 0.04],   # 4 ridge (top), nearly flat: even colour from any view
    ], dtype=np.float32)
    faces = np.array([
        [0, 4, 1], [1, 4, 2], [2, 4, 3], [3, 4, 0],   # top
        [0, 1, 2], [0, 2, 3],                          # bottom (flat)
    ], dtype=np.uint32)
    return vertices, faces


def cylinder_mesh(segments: int = 24, height: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed unit-radius cylinder standing on z = 0 (scale x, y by the radius, z by the height)."""
    angle = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(angle), np.sin(angle)])
    bottom = np.column_stack([ring, np.zeros(segments)])
    top = np.column_stack([ring, np.full(segments, height)])
    vertices = np.vstack([bottom, top, [[0.0, 0.0, 0.0]], [[0.0, 0.0, height]]]).astype(np.float32)
    b, t, cb, ct = 0, segments, 2 * segments, 2 * segments + 1
    faces = []
    for k in range(segments):
        n = (k + 1) % segments
        faces += [[b + k, b + n, t + n], [b + k, t + n, t + k],     # side
                  [cb, b + n, b + k], [ct, t + k, t + n]]           # caps
    return vertices, np.array(faces, dtype=np.uint32)


def heading_quaternions(heading_rad: np.ndarray) -> np.ndarray:
    """(M,4) float32 wxyz rotations about +z by the heading (radians CCW from +x)."""
    half = 0.5 * np.asarray(heading_rad, dtype=np.float64)
    out = np.zeros((half.size, 4), dtype=np.float32)
    out[:, 0] = np.cos(half)
    out[:, 3] = np.sin(half)
    return out


def display_size(radius: np.ndarray, sector_radius: float) -> np.ndarray:
    """Per-aircraft symbol scale: the protected radius, but never below a legible fraction of the
    sector (1.2 % of R_w).  The symbol is drawn a little larger than the protected radius, so small aircraft in a big sector remain visible."""
    return np.maximum(1.25 * np.asarray(radius, dtype=np.float64), 0.012 * float(sector_radius)).astype(np.float32)


# ---------------------------------------------------------------------------- lines
def circle_segments(center: np.ndarray, radius: float | np.ndarray, segments: int = 64,
                    z: float = 0.0) -> np.ndarray:
    """(K*segments, 2, 3) line segments of circles; center (2,) or (K,2), radius scalar or (K,)."""
    center = np.atleast_2d(np.asarray(center, dtype=np.float64))
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (center.shape[0],))
    angle = np.linspace(0.0, 2 * np.pi, segments + 1)
    ring = np.column_stack([np.cos(angle), np.sin(angle)])                  # (S+1, 2)
    pts = center[:, None, :] + radius[:, None, None] * ring[None, :, :]     # (K, S+1, 2)
    out = np.empty((center.shape[0], segments, 2, 3), dtype=np.float32)
    out[:, :, 0, :2] = pts[:, :-1]
    out[:, :, 1, :2] = pts[:, 1:]
    out[:, :, :, 2] = z
    return out.reshape(-1, 2, 3)


def star_segments(origin: np.ndarray, ends: np.ndarray, z: float = 0.0) -> np.ndarray:
    """(K, 2, 3) segments from one origin (2,) to each of ends (K,2)."""
    ends = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
    out = np.empty((ends.shape[0], 2, 3), dtype=np.float32)
    out[:, 0, :2] = np.asarray(origin, dtype=np.float64)[None, :]
    out[:, 1, :2] = ends
    out[:, :, 2] = z
    return out


def trail_segments(history: np.ndarray, valid: np.ndarray, z: float = 0.0) -> np.ndarray:
    """Segments joining consecutive samples of a (K, M, 2) history where both ends are valid
    (valid (K, M) bool).  Returns (S, 2, 3) float32."""
    if history.shape[0] < 2:
        return np.zeros((0, 2, 3), dtype=np.float32)
    ok = valid[:-1] & valid[1:]
    a = history[:-1][ok]
    b = history[1:][ok]
    out = np.empty((a.shape[0], 2, 3), dtype=np.float32)
    out[:, 0, :2] = a
    out[:, 1, :2] = b
    out[:, :, 2] = z
    return out


# ---------------------------------------------------------------------------- heat map
# a perceptual dark-blue -> purple -> orange -> yellow ramp (inferno-like), low Phi = dark
_RAMP = np.array([
    [0, 0, 4], [31, 12, 72], [85, 15, 109], [136, 34, 106], [186, 54, 85],
    [227, 89, 51], [249, 140, 10], [249, 201, 50], [252, 255, 164]], dtype=np.float64)


def phi_rgb(phi: np.ndarray, gamma: float = 1.0, mask: np.ndarray | None = None,
            equalize: bool = False) -> np.ndarray:
    """Colour a Phi grid (values in [0, 1]; NaN = no data) as (H, W, 3) uint8, dark = low Phi.

    Linear by default (a gamma < 1 stretches the low values near the target).  ``equalize`` colours
    by rank among the cells of ``mask`` (default: all finite cells) instead: in a large sector Phi
    sits within a few per cent of 1 almost everywhere, and ranks show its structure (the valley to
    the target, the rise around each close threat) whatever the scale."""
    phi = np.asarray(phi, dtype=np.float64)
    bad = ~np.isfinite(phi)
    x = np.clip(np.where(bad, 1.0, phi), 0.0, 1.0)
    if equalize:
        use = ~bad if mask is None else (~bad & np.asarray(mask, dtype=bool))
        if use.any():
            ref = np.sort(x[use])
            x = np.searchsorted(ref, x, side="right") / ref.size
    x = x ** gamma
    pos = x * (len(_RAMP) - 1)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, len(_RAMP) - 1)
    frac = (pos - lo)[..., None]
    out = _RAMP[lo] * (1.0 - frac) + _RAMP[hi] * frac
    out[bad] = (40, 40, 48)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
