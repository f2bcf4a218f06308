"""Pure geometry, colour and layout helpers of the 3D viewer (no viser, no service: numpy only).

Owns the priority-class palette and legend, the aircraft / obstacle / speed-vector / separation-ring
meshes, heading quaternions, circle, trail and pair line segments, the plan-view furniture (range
rings, north marker, scale bar), the camera projection of a viewer tab (:class:`CameraPose`,
:func:`project`), the data-block layout (:func:`declutter`, :func:`data_block_texts`) and the Phi
heat-map colouring.  Everything here is a pure function of its arguments so the viewer's look can be
unit-tested without a browser or a server.

Scene convention: z up, ground plane z = 0, 1 scene unit = 1 length unit of the scenario, +y north
(atc scenarios: headings are degrees clockwise from north).  Camera convention (viser's): the
camera's rotation R has columns (right, down, forward) in world coordinates and
p_world = R p_camera + t; a pixel is (u, v) from the top-left corner.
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
RING_COLOR = (70, 96, 120)               # range rings
NORTH_COLOR = (200, 220, 235)            # north marker
SCALE_COLOR = (220, 230, 240)            # scale bar
CONFLICT_COLOR = (255, 150, 30)          # line joining a predicted conflict (CPA under the minimum)
LEADER_COLOR = (150, 165, 180)           # data-block leader lines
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


def legend_html(vector_seconds: float = 60.0) -> str:
    """The colour legend for the panel (swatches as inline-styled HTML)."""
    def swatch(rgb, text):
        return (f'<div style="display:flex;align-items:center;gap:6px;margin:1px 0">'
                f'<span style="display:inline-block;width:12px;height:12px;border-radius:2px;'
                f'background:rgb{tuple(rgb)}"></span><span>{text}</span></div>')

    rows = [swatch(CLASS_COLORS[0], "class 0 &mdash; emergency / faulty / obstacle"),
            swatch(CLASS_COLORS[1], "class 1 (highest right of way)"),
            swatch(CLASS_COLORS[2], "class 2"), swatch(CLASS_COLORS[3], "class 3"),
            swatch(CLASS_COLORS[4], "class 4"), swatch(HIGH_CLASS_COLOR, "class 5 and above"),
            swatch(LOS_COLOR, "loss of separation (and the line joining the pair)"),
            swatch(CONFLICT_COLOR, "predicted conflict (line joining the pair)"),
            swatch(SENSING_COLOR, "selected: sensing ring"),
            swatch(THREAT_COLOR, "selected: close threats")]
    return '<div style="font-size:0.8em;line-height:1.25">' + "".join(rows) + \
        '<div style="opacity:0.7;margin-top:3px">dim = arrived / holding. The stick ahead of each aircraft: ' \
        f'where it will be in {vector_seconds:g} s at its present speed. Data block: callsign and class; speed and ' \
        'heading.</div></div>'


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


def speed_vector_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A flat bar from x = 0 to x = 1, 1 wide: one instance per aircraft, scaled per axis by
    (speed x look-ahead, line width, 1) and placed / rotated like the aircraft itself, so the
    predicted-track vector moves with the aircraft's own transforms (no extra data per push)."""
    vertices = np.array([[0.0, -0.5, 0.0], [1.0, -0.5, 0.0], [1.0, 0.5, 0.0], [0.0, 0.5, 0.0]], dtype=np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    return vertices, faces


def ring_mesh(segments: int = 48, inner: float = 0.93) -> tuple[np.ndarray, np.ndarray]:
    """A flat annulus of outer radius 1 and inner radius ``inner`` (the separation circle: scale it
    by the protected radius)."""
    angle = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(segments)])
    vertices = np.vstack([ring, inner * ring]).astype(np.float32)
    k = np.arange(segments)
    n = (k + 1) % segments
    faces = np.concatenate([np.column_stack([k, n, segments + n]), np.column_stack([k, segments + n, segments + k])])
    return vertices, faces.astype(np.uint32)


# ---------------------------------------------------------------------------- plan-view furniture
def nice_length(limit: float) -> float:
    """The largest 1, 2 or 5 x 10^k not above ``limit`` (> 0): scale-bar and range-ring steps."""
    if not np.isfinite(limit) or limit <= 0:
        return 1.0
    power = 10.0 ** np.floor(np.log10(limit))
    for mantissa in (5.0, 2.0, 1.0):
        if mantissa * power <= limit * (1 + 1e-9):
            return float(mantissa * power)
    return float(power)


def range_ring_radii(sector_radius: float, rings: int = 3) -> np.ndarray:
    """Radii of the range rings inside the sector: multiples of a round step of about R / rings."""
    step = nice_length(sector_radius / rings)
    radii = step * np.arange(1, int(np.ceil(sector_radius / step)) + 1)
    return radii[radii < sector_radius * (1 - 1e-6)]


def north_marker_segments(sector_radius: float, z: float = 0.0) -> np.ndarray:
    """(3, 2, 3) segments of an arrow just north of the sector boundary, pointing north (+y)."""
    R = float(sector_radius)
    base, tip, half = 1.03 * R, 1.13 * R, 0.025 * R
    ends = np.array([[[0.0, base], [0.0, tip]], [[-half, tip - 1.6 * half], [0.0, tip]],
                     [[half, tip - 1.6 * half], [0.0, tip]]])
    out = np.zeros((3, 2, 3), dtype=np.float32)
    out[:, :, :2] = ends
    out[:, :, 2] = z
    return out


def scale_bar_segments(start: np.ndarray, along: np.ndarray, across: np.ndarray, length: float,
                       tick: float, z: float = 0.0) -> np.ndarray:
    """(4, 2, 3) segments of a scale bar on the ground: the bar from ``start`` along the unit vector
    ``along`` (2,), with end ticks and a middle tick of half height along ``across`` (2,)."""
    start, along, across = (np.asarray(v, dtype=np.float64)[:2] for v in (start, along, across))
    end, middle = start + length * along, start + 0.5 * length * along
    ends = np.array([[start, end], [start, start + tick * across], [end, end + tick * across],
                     [middle, middle + 0.5 * tick * across]])
    out = np.zeros((4, 2, 3), dtype=np.float32)
    out[:, :, :2] = ends
    out[:, :, 2] = z
    return out


def pair_segments(position: np.ndarray, first: np.ndarray, second: np.ndarray, z: float = 0.0) -> np.ndarray:
    """(K, 2, 3) segments joining position[first[k]] and position[second[k]]."""
    out = np.empty((np.size(first), 2, 3), dtype=np.float32)
    out[:, 0, :2] = position[first]
    out[:, 1, :2] = position[second]
    out[:, :, 2] = z
    return out


# ---------------------------------------------------------------------------- camera of one viewer tab
class CameraPose:
    """What a browser tab's camera looks at: viser's wxyz rotation (columns right, down, forward),
    position, look-at point, vertical field of view (radians) and the canvas size in pixels."""

    __slots__ = ("wxyz", "position", "look_at", "fov", "width", "height")

    def __init__(self, wxyz, position, look_at, fov: float, width: int, height: int):
        self.wxyz = np.asarray(wxyz, dtype=np.float64).reshape(4)
        self.position = np.asarray(position, dtype=np.float64).reshape(3)
        self.look_at = np.asarray(look_at, dtype=np.float64).reshape(3)
        self.fov = float(fov)
        self.width = max(int(width), 1)
        self.height = max(int(height), 1)

    @property
    def rotation(self) -> np.ndarray:
        """The 3x3 rotation matrix of wxyz (columns: right, down, forward in world coordinates)."""
        w, x, y, z = self.wxyz / max(float(np.linalg.norm(self.wxyz)), 1e-12)
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])

    @property
    def focal(self) -> float:
        """Focal length in pixels: f = (H / 2) / tan(fov / 2)."""
        return 0.5 * self.height / np.tan(0.5 * self.fov)

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.look_at - self.position))

    def world_per_pixel(self, depth: np.ndarray | float) -> np.ndarray:
        """Scene units per screen pixel at a depth along the view axis: depth / f."""
        return np.asarray(depth, dtype=np.float64) / self.focal

    def ground_point(self, u: float, v: float) -> np.ndarray | None:
        """Where the ray through pixel (u, v) meets the ground z = 0 (None: it does not)."""
        f = self.focal
        ray = self.rotation @ np.array([(u - 0.5 * self.width) / f, (v - 0.5 * self.height) / f, 1.0])
        if ray[2] >= -1e-9:
            return None
        t = -self.position[2] / ray[2]
        return None if t <= 0 else self.position + t * ray


def camera_wxyz(position, look_at, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """viser's camera rotation (wxyz) for a camera at ``position`` looking at ``look_at``: columns
    forward = (look_at - position) / |.|, down = -(up without its forward part), right = down x forward."""
    forward = np.asarray(look_at, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    up = np.asarray(up, dtype=np.float64)
    down = -(up - np.dot(up, forward) * forward)
    if np.linalg.norm(down) < 1e-9:                 # looking along up: any perpendicular will do
        down = -np.array([0.0, 1.0, 0.0]) + np.dot([0.0, 1.0, 0.0], forward) * forward
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    m = np.column_stack([right, down, forward])
    # rotation matrix -> unit quaternion (w, x, y, z), the numerically stable branch for each case
    trace = np.trace(m)
    if trace > 0:
        k = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * k, (m[2, 1] - m[1, 2]) / k, (m[0, 2] - m[2, 0]) / k, (m[1, 0] - m[0, 1]) / k]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        k = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / k, 0.25 * k, (m[0, 1] + m[1, 0]) / k, (m[0, 2] + m[2, 0]) / k]
    elif m[1, 1] > m[2, 2]:
        k = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / k, (m[0, 1] + m[1, 0]) / k, 0.25 * k, (m[1, 2] + m[2, 1]) / k]
    else:
        k = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / k, (m[0, 2] + m[2, 0]) / k, (m[1, 2] + m[2, 1]) / k, 0.25 * k]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def project(points: np.ndarray, camera: CameraPose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) and depth of (M, 3) world points: p_cam = R^T (p - t),
    u = W/2 + f x/z, v = H/2 + f y/z.  Points behind the camera get depth <= 0."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3) - camera.position
    cam = p @ camera.rotation                      # rows: R^T (p - t)
    depth = cam[:, 2]
    safe = np.where(depth > 1e-9, depth, np.nan)
    f = camera.focal
    return 0.5 * camera.width + f * cam[:, 0] / safe, 0.5 * camera.height + f * cam[:, 1] / safe, depth


def screen_offset_points(points: np.ndarray, camera: CameraPose, depth: np.ndarray, right_px: np.ndarray | float,
                         up_px: np.ndarray | float) -> np.ndarray:
    """World points that appear ``right_px`` right of and ``up_px`` above each of ``points`` on the
    screen, at the same depth (in the plane parallel to the image through each point)."""
    rotation = camera.rotation
    scale = camera.world_per_pixel(depth)[:, None]
    right = np.asarray(right_px, dtype=np.float64).reshape(-1, 1)
    up = np.asarray(up_px, dtype=np.float64).reshape(-1, 1)
    return np.asarray(points, dtype=np.float64) + scale * (right * rotation[None, :, 0] - up * rotation[None, :, 1])


# ---------------------------------------------------------------------------- data blocks
# measured in chromium at viser's font_screen_scale 1.0: "RND0001" is a 55 x 15 px box, the block
# "RND0001 c1 / 429 kt 121°" 71 x 28 px (dark text on a light box)
CHAR_PX = 6.6                     # one character of a label, pixels (capitals and digits)
LINE_PX = 13.5                    # one line of a label, pixels
LABEL_PAD_PX = 3.0
LEADER_PX = (12.0, 12.0)          # a label starts this far right/left and above/below its aircraft
# where a label may go around its aircraft, tried in this order: NE, SE, NW, SW (sx, sy: its side)
PLACEMENTS = ((1, -1), (1, 1), (-1, -1), (-1, 1))


def label_size_px(chars: np.ndarray, lines: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Width and height in pixels of labels with ``chars`` characters on their longest line."""
    chars = np.asarray(chars, dtype=np.float64)
    return chars * CHAR_PX + 2 * LABEL_PAD_PX, np.broadcast_to(np.asarray(lines, dtype=np.float64) * LINE_PX
                                                               + 2 * LABEL_PAD_PX, chars.shape)


def _cell_keys(x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, cell: float,
               owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner, cell key) for every square screen cell of side ``cell`` each rectangle touches (a
    rectangle is given by its corners x0 <= x1, y0 <= y1 in pixels)."""
    c0, c1 = np.floor(x0 / cell).astype(np.int64), np.floor(x1 / cell).astype(np.int64)
    r0, r1 = np.floor(y0 / cell).astype(np.int64), np.floor(y1 / cell).astype(np.int64)
    nc, nr = c1 - c0 + 1, r1 - r0 + 1
    count = nc * nr
    who = np.repeat(np.arange(owner.size), count)
    k = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)    # index within its rectangle
    col = c0[who] + k % nc[who]
    row = r0[who] + k // nc[who]
    return owner[who], ((col + (1 << 20)) << 22) | (row + (1 << 20))


class Occupancy:
    """Screen cells taken by labels, each with its owner (a candidate index; -2 for a fixed label;
    -1 means free): sorted keys + owners."""

    def __init__(self, keys: np.ndarray | None = None, owners: np.ndarray | None = None):
        keys = np.zeros(0, dtype=np.int64) if keys is None else np.asarray(keys, dtype=np.int64)
        owners = np.full(keys.size, -1, dtype=np.int64) if owners is None else np.asarray(owners, dtype=np.int64)
        order = np.argsort(keys, kind="stable")
        self.keys, self.owners = keys[order], owners[order]

    def owner_of(self, keys: np.ndarray) -> np.ndarray:
        """The owner of each cell, -1 where the cell is free (a binary search per key)."""
        if self.keys.size == 0:
            return np.full(keys.size, -1, dtype=np.int64)
        at = np.minimum(np.searchsorted(self.keys, keys), self.keys.size - 1)
        return np.where(self.keys[at] == keys, self.owners[at], -1)

    def replace(self, owners: np.ndarray, keys: np.ndarray, new_owners: np.ndarray) -> "Occupancy":
        """These owners' cells are freed and the new cells taken."""
        keep = ~np.isin(self.owners, owners)
        return Occupancy(np.concatenate([self.keys[keep], keys]), np.concatenate([self.owners[keep], new_owners]))


def place_labels(u: np.ndarray, v: np.ndarray, width: np.ndarray, height: np.ndarray, order: np.ndarray,
                 occupied: Occupancy | None = None, limit: int | None = None, forced: np.ndarray | None = None,
                 cell: float = 12.0, rounds: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray, Occupancy]:
    """Non-overlapping label rectangles for candidates, most important first.

    Each candidate (screen point u, v; label width x height px) may take one of the PLACEMENTS
    around its point.  A parallel greedy, a few vectorised rounds per placement instead of one
    Python step per label: in a round every candidate whose rectangle touches no cell taken by
    another candidate claims its cells; it wins when it is the most important claimant of all of
    them; winners take their cells (giving up any they held: a tag grows into a block), the beaten
    try again next round, the blocked try the next placement.  ``forced`` candidates are placed
    first (the selected aircraft and its threats): among themselves like the others, and NE whatever
    they overlap when they fit nowhere.

    Returns (chosen candidates, their label's left x and bottom y in px, the new occupancy)."""
    order = np.asarray(order, dtype=np.int64)
    taken = occupied if occupied is not None else Occupancy()
    left = np.full(u.size, np.nan)
    bottom = np.full(u.size, np.nan)
    rank = np.full(u.size, np.iinfo(np.int64).max)

    def rectangle(idx: np.ndarray, placement: tuple[int, int]) -> tuple[np.ndarray, ...]:
        sx, sy = placement
        x0 = u[idx] + LEADER_PX[0] if sx > 0 else u[idx] - LEADER_PX[0] - width[idx]
        y1 = v[idx] - LEADER_PX[1] if sy < 0 else v[idx] + LEADER_PX[1] + height[idx]
        return x0, y1 - height[idx], x0 + width[idx], y1

    chosen: list[np.ndarray] = []
    if forced is not None and np.any(forced[order]):
        # the forced ones avoid each other where they can; those that fit nowhere go NE anyway
        must = order[forced[order]]
        placed, p_left, p_bottom, taken = place_labels(u, v, width, height, must, taken, cell=cell, rounds=rounds)
        left[placed], bottom[placed] = p_left, p_bottom
        rest = must[~np.isin(must, placed)]
        x0, y0, x1, y1 = rectangle(rest, PLACEMENTS[0])
        left[rest], bottom[rest] = x0, y1
        who, keys = _cell_keys(x0, y0, x1, y1, cell, rest)
        taken = taken.replace(rest, keys, who)
        chosen += [placed, rest]
        order = order[~forced[order]]
    budget = np.inf if limit is None else max(0, limit - sum(c.size for c in chosen))
    if np.isfinite(budget):
        order = order[:int(4 * budget) + 16]          # far down the list nothing would be placed anyway
    rank[order] = np.arange(order.size)
    waiting = order
    for placement in PLACEMENTS:
        deferred: list[np.ndarray] = []
        for _ in range(rounds):
            if waiting.size == 0 or budget <= 0:
                break
            x0, y0, x1, y1 = rectangle(waiting, placement)
            who, keys = _cell_keys(x0, y0, x1, y1, cell, waiting)
            holder = taken.owner_of(keys)
            bad = np.zeros(u.size, dtype=bool)
            bad[who[(holder != -1) & (holder != who)]] = True    # touches another label: not at this placement
            claim = ~bad[who]
            who, keys = who[claim], keys[claim]
            # per cell, claimants by importance: all but the first of each cell are beaten
            by_cell = np.lexsort((rank[who], keys))
            keys_sorted = keys[by_cell]
            later = np.zeros(keys_sorted.size, dtype=bool)
            later[1:] = keys_sorted[1:] == keys_sorted[:-1]
            beaten = np.zeros(u.size, dtype=bool)
            beaten[who[by_cell[later]]] = True
            win = waiting[~bad[waiting] & ~beaten[waiting]]
            if np.isfinite(budget):
                win = win[:int(budget)]
                budget -= win.size
            deferred.append(waiting[bad[waiting]])
            wx0, wy0, wx1, wy1 = rectangle(win, placement)
            left[win], bottom[win] = wx0, wy1
            new_who, new_keys = _cell_keys(wx0, wy0, wx1, wy1, cell, win)
            taken = taken.replace(win, new_keys, new_who)
            chosen.append(win)
            waiting = waiting[~bad[waiting] & beaten[waiting]]           # beaten: another round here
        # blocked here (and any still beaten): the next placement, in importance order
        waiting = np.concatenate(deferred + [waiting]) if deferred else waiting
        waiting = waiting[np.argsort(rank[waiting], kind="stable")]
    if not chosen:
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), taken
    picked = np.concatenate(chosen)
    return picked, left[picked], bottom[picked], taken


def fixed_occupancy(left: np.ndarray, top: np.ndarray, right: np.ndarray, bottom: np.ndarray,
                    cell: float = 12.0) -> Occupancy:
    """The screen cells under fixed labels (range-ring labels, the north marker): no data block goes there."""
    left = np.asarray(left, dtype=np.float64)
    ok = np.isfinite(left) & np.isfinite(top) & np.isfinite(right) & np.isfinite(bottom)
    owners = np.full(int(ok.sum()), -2, dtype=np.int64)
    _, keys = _cell_keys(left[ok], np.asarray(top)[ok], np.asarray(right)[ok], np.asarray(bottom)[ok], cell, owners)
    return Occupancy(keys, np.full(keys.size, -2, dtype=np.int64))


def declutter(u: np.ndarray, v: np.ndarray, order: np.ndarray, forced: np.ndarray, block_chars: np.ndarray,
              tag_chars: np.ndarray, *, block_lines: int = 2, max_blocks: int = 60, max_tags: int = 300,
              blocks: bool = True, occupied: Occupancy | None = None) \
        -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Which aircraft get a full data block and which only a callsign tag, with no two labels
    overlapping on screen (labels stay legible whatever the traffic).

    The forced candidates (selected, its threats) get blocks first; then every other candidate gets
    a callsign tag where one fits (most important first: callsigns are kept before blocks grow);
    then the most important tags grow into full blocks where a block fits, up to ``max_blocks``;
    at most ``max_tags`` tags remain; nothing goes over the ``occupied`` cells (fixed labels).
    Returns (block candidates, their left and bottom px; tag candidates, their left and bottom px)."""
    bw, bh = label_size_px(block_chars, block_lines)
    tw, th = label_size_px(tag_chars, 1)
    order = np.asarray(order, dtype=np.int64)
    forced = np.asarray(forced, dtype=bool)
    b, bl, bb, taken = place_labels(u, v, bw, bh, order[forced[order]], occupied=occupied, forced=forced)
    rest = order[~forced[order]]
    grow = max_blocks - b.size if blocks else 0
    t, tl, tb, taken = place_labels(u, v, tw, th, rest, occupied=taken, limit=max_tags + max(grow, 0))
    if grow > 0 and t.size:
        ranked = rest[np.isin(rest, t)]                  # the tagged, in importance order
        g, gl, gb, taken = place_labels(u, v, bw, bh, ranked, occupied=taken, limit=grow)
        grown = np.isin(t, g)
        b, bl, bb = np.concatenate([b, g]), np.concatenate([bl, gl]), np.concatenate([bb, gb])
        t, tl, tb = t[~grown], tl[~grown], tb[~grown]
    if t.size > max_tags:                                # the least important tags go
        keep = np.argsort(_rank_in(rest, t), kind="stable")[:max_tags]
        keep = np.sort(keep)
        t, tl, tb = t[keep], tl[keep], tb[keep]
    return b, bl, bb, t, tl, tb


def _rank_in(order: np.ndarray, members: np.ndarray) -> np.ndarray:
    """The position of each of ``members`` in ``order``."""
    position = np.empty(int(max(order.max(initial=0), members.max(initial=0))) + 1, dtype=np.int64)
    position[order] = np.arange(order.size)
    return position[members]


UNABLE_SUFFIX = " UNABLE"        # a data block's mark of an aircraft that reported no conflict-free command


def data_block_texts(callsign: np.ndarray, priority: np.ndarray, mode: np.ndarray, speed: np.ndarray,
                     heading: np.ndarray, speed_unit: str, altitude: np.ndarray | None = None,
                     unable: np.ndarray | None = None) -> np.ndarray:
    """The text of full data blocks, one per aircraft given (numpy string operations, no Python
    loop): line 1 callsign and class (or EMRG / FLTY / OBST for class 0), then UNABLE where its
    safety filter found no conflict-free command (``unable``), line 2 speed and heading, line 3 the
    altitude when the snapshot has one."""
    callsign = np.asarray(callsign).astype(str)
    priority = np.asarray(priority, dtype=np.int64)
    mode = np.asarray(mode).astype(str)
    tag = np.char.add("c", priority.astype(str))
    tag = np.where(mode == "emergency", "EMRG", np.where(mode == "faulty", "FLTY", tag))
    tag = np.where(np.isin(mode, ("obstacle", "moving_obstacle")), "OBST", tag)
    unit = "kt" if speed_unit == "kt" else speed_unit.replace("units/s", "u/s")
    speed = np.asarray(speed, dtype=np.float64)
    digits = 0 if unit == "kt" else 2
    speed_text = np.char.mod(f"%.{digits}f", np.where(np.isfinite(speed), speed, 0.0))
    heading_text = np.char.zfill(np.char.mod("%.0f", np.mod(np.rint(np.asarray(heading, dtype=np.float64)), 360)), 3)
    line1 = np.char.add(np.char.add(callsign, " "), tag)
    if unable is not None:
        line1 = np.char.add(line1, np.where(np.asarray(unable, dtype=bool), UNABLE_SUFFIX, ""))
    line2 = np.char.add(np.char.add(np.char.add(speed_text, f" {unit} "), heading_text), "\u00b0")
    text = np.char.add(np.char.add(line1, "\n"), line2)
    if altitude is not None:
        text = np.char.add(np.char.add(text, "\nFL"), np.char.zfill(np.char.mod(
            "%.0f", np.asarray(altitude, dtype=np.float64) / 100.0), 3))
    return text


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
