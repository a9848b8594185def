"""The simulator's shape library: watertight triangle meshes with known dimensions.

Every mesh is in its OBJECT FRAME (metres): origin at the centre of the object's bottom face, z up,
the object resting on z = 0; a handle (mug, pitcher, drill grip) lies on the object's +y side, so a
scene can yaw it away from the camera. Every mesh is watertight, consistently oriented and has
outward normals.

All meshes are built as ONE closed surface, without booleans: boxes and stacks of boxes are exact
polyhedra; curved shapes are surfaces of revolution (64 or 48 sectors, so radii are within 0.1 mm)
with windows cut where a handle or grip joins, the handle lofted from window to window. A few
thousand triangles each.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import open3d as o3d

from clasp_perception.errors import ClaspError
from clasp_perception.io.native import read_triangle_mesh

CHEEZIT_SIZE = (0.06, 0.158, 0.21)  # YCB 003_cracker_box, (depth, width, height) in m


@dataclass
class Shape:
    """An object-frame mesh, its class, the dimensions it was built from (m) and, for objects with a
    handle, (K, 3) object-frame points on the handle's surface (outside the body)."""

    name: str
    object_class: str
    mesh: o3d.geometry.TriangleMesh
    params: dict
    handle_points: np.ndarray | None = None


# --- boxes -------------------------------------------------------------------------------------


def _box_union_mesh(boxes: list[tuple[np.ndarray, np.ndarray]]) -> o3d.geometry.TriangleMesh:
    """The exact surface of a union of axis-aligned boxes given as (lo, hi) corners.

    The union is cut into the cells of the rectilinear grid of all box planes (planes that separate
    identical slabs are dropped); faces between an occupied and an empty cell are the surface, so it
    has no T-junctions. Watertight unless two boxes touch only along an edge or at a corner.
    """
    lo = np.array([b[0] for b in boxes], dtype=np.float64)
    hi = np.array([b[1] for b in boxes], dtype=np.float64)
    coords = [np.unique(np.concatenate([lo[:, a], hi[:, a]])) for a in range(3)]
    centres = [(c[:-1] + c[1:]) / 2 for c in coords]
    cx, cy, cz = np.meshgrid(*centres, indexing="ij")
    occ = np.zeros(cx.shape, dtype=bool)
    for b_lo, b_hi in zip(lo, hi):
        occ |= (cx > b_lo[0]) & (cx < b_hi[0]) & (cy > b_lo[1]) & (cy < b_hi[1]) & (cz > b_lo[2]) & (cz < b_hi[2])
    for a in range(3):  # drop planes between identical slabs
        keep_slab = np.ones(occ.shape[a], dtype=bool)
        keep_plane = np.ones(len(coords[a]), dtype=bool)
        same = np.all(np.diff(occ, axis=a) == 0, axis=tuple(b for b in range(3) if b != a))
        keep_slab[1:][same] = False
        keep_plane[1:-1][same] = False
        occ = np.compress(keep_slab, occ, axis=a)
        coords[a] = coords[a][keep_plane]
    occ = np.pad(occ, 1)  # cell (i, j, k) of occ now spans coords[i-1 .. i]
    shape = [len(c) for c in coords]
    quads = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        d = np.diff(occ.astype(np.int8), axis=a)  # -1: occupied below plane, +1: above
        idx = np.argwhere(d != 0)  # plane index along a, padded cell index along b and c
        sign = d[tuple(idx.T)]
        i0 = np.zeros((len(idx), 3), dtype=np.int64)
        i0[:, a] = idx[:, a]
        i0[:, b] = idx[:, b] - 1
        i0[:, c] = idx[:, c] - 1
        eb, ec = np.eye(3, dtype=np.int64)[b], np.eye(3, dtype=np.int64)[c]
        corners = np.stack([i0, i0 + eb, i0 + eb + ec, i0 + ec], axis=1)  # normal +a
        corners[sign > 0] = corners[sign > 0][:, ::-1]
        quads.append(corners)
    quads = np.concatenate(quads)
    flat = np.ravel_multi_index(tuple(quads.reshape(-1, 3).T), shape).reshape(-1, 4)
    used, inverse = np.unique(flat, return_inverse=True)
    ijk = np.stack(np.unravel_index(used, shape), axis=1)
    vertices = np.stack([coords[a][ijk[:, a]] for a in range(3)], axis=1)
    q = inverse.reshape(-1, 4)
    triangles = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return _o3d_mesh(vertices, triangles)


def box(size) -> Shape:
    """A box of size (sx, sy, sz) m, centred on the z axis, resting on z = 0."""
    s = _positive(size, "box size", 3)
    mesh = _box_union_mesh([(np.array([-s[0] / 2, -s[1] / 2, 0.0]), np.array([s[0] / 2, s[1] / 2, s[2]]))])
    return Shape("box", "box", mesh, {"size": s})


def aab_box(rng: np.random.Generator, voxel_size: float = 0.007, min_voxels: int = 2, max_voxels: int = 41) -> Shape:
    """The paper's random axis-aligned box (AAB): each side a uniform whole number of voxels in
    [min_voxels, max_voxels] of a ``voxel_size`` m grid."""
    voxels = rng.integers(min_voxels, max_voxels + 1, size=3)
    shape = box(voxels * voxel_size)
    shape.name = "aab_box"
    shape.params.update(voxels=[int(v) for v in voxels], voxel_size=float(voxel_size))
    return shape


_DIRECTIONS = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0), "+z": (2, 1.0)}


def stacked_boxes(sizes, direction: str = "+x") -> Shape:
    """Boxes of sizes [(sx, sy, sz), ...] m placed one after the other along ``direction`` ("+x",
    "-x", "+y", "-y" or "+z"), touching, centred on the stacking line, all resting on z = 0 (or, for
    "+z", on each other). The first box is the one at the start of the line: with the default "+x"
    and a camera looking along +x it is the front box, hiding the others. Origin: the centre of the
    footprint's bounding box."""
    if direction not in _DIRECTIONS:
        raise ClaspError(f"stacking direction {direction!r} is not one of {', '.join(_DIRECTIONS)}")
    if len(sizes) == 0:
        raise ClaspError("stacked_boxes needs at least one box size")
    sizes = [_positive(s, f"box size {i}", 3) for i, s in enumerate(sizes)]
    axis, sign = _DIRECTIONS[direction]
    boxes, start = [], 0.0
    for s in sizes:
        lo = np.array([-s[0] / 2, -s[1] / 2, 0.0])
        hi = np.array([s[0] / 2, s[1] / 2, s[2]])
        lo[axis], hi[axis] = (start, start + s[axis]) if sign > 0 else (-start - s[axis], -start)
        boxes.append((lo, hi))
        start += s[axis]
    if axis < 2:
        shift = np.zeros(3)
        shift[axis] = -sign * start / 2
        boxes = [(lo + shift, hi + shift) for lo, hi in boxes]
    mesh = _box_union_mesh(boxes)
    return Shape("stacked_boxes", "stacked_boxes", mesh, {"sizes": sizes, "direction": direction})


# --- curved and composite shapes: exact meshes built as one closed surface ------------------------


class _Builder:
    """Collects vertices and faces of one closed surface; windings are made consistent and outward
    at the end."""

    def __init__(self):
        self.vertices: list = []
        self.triangles: list = []

    def vertex(self, p) -> int:
        self.vertices.append(np.asarray(p, dtype=np.float64))
        return len(self.vertices) - 1

    def quad(self, a: int, b: int, c: int, d: int):
        self.triangles += [(a, b, c), (a, c, d)]

    def loft(self, loops: list[list[int]]):
        """Quads between consecutive closed loops of equally many, corresponding vertices."""
        for lo, hi in zip(loops[:-1], loops[1:]):
            n = len(lo)
            for k in range(n):
                self.quad(lo[k], lo[(k + 1) % n], hi[(k + 1) % n], hi[k])

    def lathe(self, profile, angles, to_xyz: Callable, skip=()) -> list[list[int]]:
        """A surface of revolution: ``profile`` [(r, a), ...] from an axis point (r = 0) to an axis
        point, swept over ``angles`` (rad, increasing, a full turn); to_xyz(r, angle, a) places a
        point. Quads (profile segment i, angle cell j) listed in ``skip`` are left open. Returns
        the vertex ids, rings[i][j] (an axis point's ring repeats one id)."""
        rings = []
        for r, a in profile:
            if r == 0:
                rings.append([self.vertex(to_xyz(0.0, 0.0, a))] * len(angles))
            else:
                rings.append([self.vertex(to_xyz(r, t, a)) for t in angles])
        m = len(angles)
        for i in range(len(profile) - 1):
            for j in range(m):
                if (i, j) in skip:
                    continue
                a, b, c, d = rings[i][j], rings[i][(j + 1) % m], rings[i + 1][(j + 1) % m], rings[i + 1][j]
                if a == b:
                    self.triangles.append((a, c, d))
                elif c == d:
                    self.triangles.append((a, b, c))
                else:
                    self.quad(a, b, c, d)
        return rings

    def mesh(self) -> o3d.geometry.TriangleMesh:
        mesh = _o3d_mesh(np.array(self.vertices), np.array(self.triangles))
        mesh.orient_triangles()
        if mesh.get_volume() < 0:
            mesh.triangles = o3d.utility.Vector3iVector(np.asarray(mesh.triangles)[:, ::-1].copy())
        mesh.compute_vertex_normals()
        return mesh


def _perimeter(na: int, nb: int) -> list[tuple[int, int]]:
    """The boundary nodes (a, b) of an (na + 1) x (nb + 1) node grid, once around."""
    return (
        [(a, 0) for a in range(na)]
        + [(na, b) for b in range(nb)]
        + [(a, nb) for a in range(na, 0, -1)]
        + [(0, b) for b in range(nb, 0, -1)]
    )


def _angles_with_window(n: int, centre: float, offsets) -> tuple[np.ndarray, int]:
    """n uniform angles over a turn (rad) with those near ``centre`` replaced by centre + offsets;
    returns the angles and the index of the window's first angle."""
    step = 2 * np.pi / n
    uniform = np.arange(n) * step
    dist = np.abs((uniform - centre + np.pi) % (2 * np.pi) - np.pi)
    kept = uniform[dist > max(np.abs(offsets)) + step / 2]
    window = (centre + np.asarray(offsets)) % (2 * np.pi)
    angles = np.sort(np.concatenate([kept, window]))
    return angles, int(np.searchsorted(angles, window.min()))


def _sample(rng: np.random.Generator | None, ranges: dict, given: dict) -> dict:
    """Parameters: each drawn uniformly from its (low, high) range (all drawn, in order, so a seed
    gives the same values whatever is given), the range's middle without an rng, or the given value."""
    drawn = {k: (rng.uniform(lo, hi) if rng is not None else (lo + hi) / 2) for k, (lo, hi) in ranges.items()}
    out = {k: float(given[k]) if given.get(k) is not None else float(v) for k, v in drawn.items()}
    for k, v in out.items():
        if not (np.isfinite(v) and v > 0):
            raise ClaspError(f"{k} must be a positive number (m), got {v!r}")
    return out


def _cup(name: str, p: dict, n_angles: int = 64, n_sections: int = 24, n_window: int = 4) -> Shape:
    """An open-topped cup of revolution about z (outer radius p["radius"] at z = 0 and
    p["top_radius"] at the rim z = p["height"], wall and floor p["wall"] thick, measured
    horizontally) with a round handle on +y: a tube of diameter p["handle_thickness"] along a circle
    of radius p["handle_radius"] in the y-z plane centred on the outer wall at height
    p["handle_z"], its ends joined into windows cut in the outer wall."""
    r0, r1, h, w = p["radius"], p["top_radius"], p["height"], p["wall"]
    loop, tube, zc = p["handle_radius"], p["handle_thickness"] / 2, p["handle_z"]
    if w >= min(r0, r1) / 2 or w >= h / 4:
        raise ClaspError(f"{name}: wall {w} m must be under half the radius and a quarter of the height")
    if loop <= 2 * tube or zc - loop - tube < 0.002 or zc + loop + tube > h - 0.002:
        raise ClaspError(
            f"{name}: a handle of radius {loop} m and thickness {2 * tube} m at {zc} m does not fit the height {h} m"
        )

    def radius_at(z):
        return r0 + (r1 - r0) * z / h

    yc = radius_at(zc)

    def end_angle(lo, hi):  # the handle circle meets the wall (x = 0) at an angle in [lo, hi]
        g = lambda t: yc + loop * np.cos(t) - radius_at(zc + loop * np.sin(t))  # noqa: E731
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if g(mid) * g(lo) > 0 else (lo, mid)
        return (lo + hi) / 2

    ends = [end_angle(0.0, np.pi), end_angle(0.0, -np.pi)]  # top, bottom
    end_z = [zc + loop * np.sin(t) for t in ends]
    u = np.linspace(-1.0, 1.0, n_window + 1)
    half_angle = np.arcsin(tube / min(radius_at(z) for z in end_z))
    angles, ja = _angles_with_window(n_angles, np.pi / 2, half_angle * u)
    wall_z = np.unique(np.concatenate([[0.0, h], *[z + tube * u for z in end_z]]))
    inner = [(radius_at(h) - w, h), (radius_at(w) - w, w), (0.0, w)]
    profile = [(0.0, 0.0)] + [(radius_at(z), z) for z in wall_z] + inner
    windows = [int(np.searchsorted(wall_z, z - tube)) + 1 for z in end_z]  # profile index of their bottom
    skip = {(i + di, ja + dj) for i in windows for di in range(n_window) for dj in range(n_window)}
    b = _Builder()
    rings = b.lathe(profile, angles, lambda r, t, z: (r * np.cos(t), r * np.sin(t), z), skip)

    def frame(t):  # centre of the handle's cross-section at circle angle t, and its in-plane normal
        return np.array([0.0, yc + loop * np.cos(t), zc + loop * np.sin(t)]), np.array([0.0, np.cos(t), np.sin(t)])

    loops, phis = [], []
    for i, t in zip(windows, ends):
        ids = [rings[i + di][ja + dj] for dj, di in _perimeter(n_window, n_window)]
        centre, normal = frame(t)
        rel = np.array([b.vertices[k] for k in ids]) - centre
        phi = np.arctan2(rel @ normal, rel[:, 0])
        order = np.argsort(phi)
        loops.append([ids[k] for k in order])
        phis.append(phi[order])
    phi = phis[0]

    def section(t):
        centre, normal = frame(t)
        return centre + tube * (np.cos(phi)[:, None] * [1.0, 0.0, 0.0] + np.sin(phi)[:, None] * normal)

    def clear(t):  # the whole cross-section at least 1 mm outside the body
        pts = section(t)
        return bool(np.all(np.hypot(pts[:, 0], pts[:, 1]) > radius_at(pts[:, 2]) + 1e-3))

    steps = np.radians(np.arange(1, 60))
    t_top = ends[0] - next(s for s in steps if clear(ends[0] - s))
    t_bottom = ends[1] + next(s for s in steps if clear(ends[1] + s))
    sections = [section(t) for t in np.linspace(t_top, t_bottom, n_sections)]
    middle = [[b.vertex(q) for q in pts] for pts in sections]
    b.loft([loops[0], *middle, loops[1]])
    params = {k: float(v) for k, v in p.items()}
    return Shape(name, name, b.mesh(), params, np.concatenate(sections))


def mug(
    rng: np.random.Generator | None = None,
    radius: float | None = None,
    height: float | None = None,
    wall: float | None = None,
    handle_radius: float | None = None,
    handle_thickness: float | None = None,
) -> Shape:
    """A ShapeNet-like mug: a cylindrical cup (open top, hollow, floor as thick as the wall) with a
    round handle on +y centred on the outer wall at mid-height. Dimensions in m; those not given
    are drawn from ``rng`` (radius 3.5-5 cm, height 8-12 cm, wall 3-6 mm, handle loop radius
    25-32 % of the height to the tube's axis, tube diameter 7-11 mm), or are mid-range without one."""
    ranges = {
        "radius": (0.035, 0.05),
        "height": (0.08, 0.12),
        "wall": (0.003, 0.006),
        "handle_radius": (0.25, 0.32),  # of the height
        "handle_thickness": (0.007, 0.011),
    }
    given = dict(
        radius=radius, height=height, wall=wall, handle_radius=handle_radius, handle_thickness=handle_thickness
    )
    p = _sample(rng, ranges, given)
    if handle_radius is None:
        p["handle_radius"] *= p["height"]
    return _cup("mug", {**p, "top_radius": p["radius"], "handle_z": p["height"] / 2})


def pitcher(
    rng: np.random.Generator | None = None,
    radius: float | None = None,
    top_radius: float | None = None,
    height: float | None = None,
    wall: float | None = None,
    handle_radius: float | None = None,
    handle_thickness: float | None = None,
) -> Shape:
    """A YCB-pitcher-like jug: an open, hollow body tapering from ``radius`` at the bottom to
    ``top_radius`` at the rim, with a big round handle on +y centred on the wall at 55 % of the
    height. Dimensions in m; those not given are drawn from ``rng`` (radius 10-12 cm, top radius
    7.5-9 cm, height 22-26 cm, wall 4-6 mm, handle loop radius 5.5-7 cm, tube diameter 1.6-2.4 cm),
    or are mid-range without one."""
    ranges = {
        "radius": (0.10, 0.12),
        "top_radius": (0.075, 0.09),
        "height": (0.22, 0.26),
        "wall": (0.004, 0.006),
        "handle_radius": (0.055, 0.07),
        "handle_thickness": (0.016, 0.024),
    }
    given = dict(radius=radius, top_radius=top_radius, height=height, wall=wall)
    given.update(handle_radius=handle_radius, handle_thickness=handle_thickness)
    p = _sample(rng, ranges, given)
    return _cup("pitcher", {**p, "handle_z": 0.55 * p["height"]})


def drill(
    rng: np.random.Generator | None = None,
    battery: tuple[float, float, float] | None = None,
    grip: tuple[float, float, float] | None = None,
    barrel_radius: float | None = None,
    barrel_length: float | None = None,
    chuck_radius: float | None = None,
    chuck_length: float | None = None,
) -> Shape:
    """A power-drill-like composite (YCB 035 scale): a battery block (x, y, z size) centred on the
    origin at the bottom; a grip box (x, y size, z length) standing on the battery's rear (+y) edge,
    3 mm in from it; on the grip a barrel cylinder along y (its rear 1.5 cm behind the grip), its
    bottom on the grip, with a thinner chuck cylinder in front of it (-y). The grip is the handle.
    Dimensions in m; those not given are drawn from ``rng`` (battery 7-8 x 10-12 x 3.5-4.5 cm,
    grip 3-3.6 x 3.5-4.5 x 9-11 cm, barrel radius 2.5-3 cm and length 15-18 cm, chuck radius
    1.2-1.6 cm and length 3-4 cm), or are mid-range without one."""
    ranges = {
        "battery_x": (0.07, 0.08),
        "battery_y": (0.10, 0.12),
        "battery_z": (0.035, 0.045),
        "grip_x": (0.03, 0.036),
        "grip_y": (0.035, 0.045),
        "grip_z": (0.09, 0.11),
        "barrel_radius": (0.025, 0.03),
        "barrel_length": (0.15, 0.18),
        "chuck_radius": (0.012, 0.016),
        "chuck_length": (0.03, 0.04),
    }
    given = dict(barrel_radius=barrel_radius, barrel_length=barrel_length)
    given.update(chuck_radius=chuck_radius, chuck_length=chuck_length)
    for key, value in (("battery", battery), ("grip", grip)):
        if value is not None:
            given.update(zip((f"{key}_x", f"{key}_y", f"{key}_z"), _positive(value, f"drill {key} size", 3)))
    p = _sample(rng, ranges, given)
    bx, by, bz = p["battery_x"], p["battery_y"], p["battery_z"]
    gx, gy, gz = p["grip_x"], p["grip_y"], p["grip_z"]
    rb, lb, rc, lc = p["barrel_radius"], p["barrel_length"], p["chuck_radius"], p["chuck_length"]
    y1 = by / 2 - 0.003  # the grip's rear face
    y0 = y1 - gy
    rear, z_axis = y1 + 0.015, bz + gz + rb
    front = rear - lb
    if gx >= bx or gx >= 1.6 * rb or y0 <= -by / 2 or front >= y0 or rc >= rb:
        raise ClaspError(
            f"drill: the grip ({gx} x {gy} m) must fit on the battery ({bx} x {by} m) and under the barrel "
            f"(radius {rb} m, length {lb} m), and the chuck (radius {rc} m) be thinner than the barrel"
        )
    b = _Builder()
    # Battery: a box gridded so that its top face has a hole exactly under the grip.
    grip_x = gx / 2 * np.linspace(-1.0, 1.0, 5)
    xs, ys, zs = np.concatenate([[-bx / 2], grip_x, [bx / 2]]), np.array([-by / 2, y0, y1, by / 2]), [0.0, bz]
    node = {}
    for ijk in np.ndindex(len(xs), len(ys), 2):
        if ijk[0] in (0, len(xs) - 1) or ijk[1] in (0, len(ys) - 1) or ijk[2] in (0, 1):
            node[ijk] = b.vertex((xs[ijk[0]], ys[ijk[1]], zs[ijk[2]]))
    dims = (len(xs), len(ys), 2)
    for axis in range(3):
        ua, va = [a for a in range(3) if a != axis]
        for side in (0, dims[axis] - 1):
            for cu, cv in np.ndindex(dims[ua] - 1, dims[va] - 1):
                if axis == 2 and side == 1 and 1 <= cu <= 4 and cv == 1:
                    continue  # the grip's footprint
                corners = []
                for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    ijk = [0, 0, 0]
                    ijk[axis], ijk[ua], ijk[va] = side, cu + du, cv + dv
                    corners.append(node[tuple(ijk)])
                b.quad(*corners)
    # Barrel and chuck: one surface of revolution about the barrel's axis, with a window over the grip.
    angles, ja = _angles_with_window(48, 1.5 * np.pi, np.arcsin(grip_x / rb))
    profile = [
        (0.0, front - lc),
        (rc, front - lc),
        (rc, front),
        (rb, front),
        (rb, y0),
        (rb, y1),
        (rb, rear),
        (0.0, rear),
    ]
    skip = {(4, ja + j) for j in range(4)}
    rings = b.lathe(profile, angles, lambda r, t, y: (r * np.cos(t), y, z_axis + r * np.sin(t)), skip)
    # Grip: four walls from the battery's hole up to the barrel's window, node by node.
    hole = [node[(1 + a, 1 + c, 1)] for a, c in _perimeter(4, 1)]
    window = [rings[4 + c][ja + a] for a, c in _perimeter(4, 1)]
    b.loft([hole, window])
    zs_handle = np.linspace(bz + 0.005, z_axis - rb - 0.005, 12)
    faces = [(s * gx / 2, y) for s in (-1, 1) for y in np.linspace(y0, y1, 5)[1:-1]]
    faces += [(x, y) for y in (y0, y1) for x in grip_x[1:-1]]
    handle = np.array([(x, y, z) for x, y in faces for z in zs_handle])
    params = {**p, "grip_y0": y0, "grip_y1": y1, "barrel_axis_z": z_axis, "barrel_front": front}
    return Shape("drill", "drill", b.mesh(), {k: float(v) for k, v in params.items()}, handle)


def mesh_file(path, scale=(1.0, 1.0, 1.0)) -> Shape:
    """A watertight mesh read from an .obj, .ply or .stl file (open3d), scaled per axis by ``scale``
    and translated so that the centre of its bounding box's bottom face is at the origin. Raises
    ClaspError naming the file if it is missing, unreadable, empty or not watertight."""
    path = Path(path)
    s = _positive(scale, "mesh scale", 3)
    if not path.is_file():
        raise ClaspError("mesh file not found", path)
    if path.suffix.lower() not in (".obj", ".ply", ".stl"):
        raise ClaspError(f"unsupported mesh format {path.suffix!r} (use .obj, .ply or .stl)", path)
    mesh = read_triangle_mesh(path)
    mesh.remove_duplicated_vertices()  # .stl stores each triangle's corners separately
    mesh.vertices = o3d.utility.Vector3dVector(np.asarray(mesh.vertices) * s)
    non_manifold = len(mesh.get_non_manifold_edges(allow_boundary_edges=True))
    boundary = len(mesh.get_non_manifold_edges(allow_boundary_edges=False)) - non_manifold
    if non_manifold or boundary:
        raise ClaspError(f"mesh is not watertight: {non_manifold} non-manifold edges, {boundary} boundary edges", path)
    if not mesh.is_vertex_manifold():
        n = len(mesh.get_non_manifold_vertices())
        raise ClaspError(f"mesh is not watertight: {n} non-manifold vertices", path)
    if mesh.is_self_intersecting():
        raise ClaspError("mesh is not watertight: it intersects itself", path)
    if not mesh.is_orientable():
        raise ClaspError("mesh is not orientable", path)
    mesh.orient_triangles()
    if mesh.get_volume() < 0:
        mesh.triangles = o3d.utility.Vector3iVector(np.asarray(mesh.triangles)[:, ::-1].copy())
    lo, hi = mesh.get_min_bound(), mesh.get_max_bound()
    mesh.translate([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    mesh.compute_vertex_normals()
    size = [float(v) for v in hi - lo]
    return Shape(path.stem, "mesh", mesh, {"path": str(path), "scale": s, "size": size})


def _stacked_aab(rng: np.random.Generator) -> Shape:
    """Three random AABs (as ``aab_box``) stacked along +x."""
    sizes = [aab_box(rng).params["size"] for _ in range(3)]
    return stacked_boxes(sizes)


SHAPES: dict[str, Callable[[np.random.Generator], Shape]] = {
    "aab_box": aab_box,
    "cheezit": lambda rng: box(CHEEZIT_SIZE),
    "cheezit_stack": lambda rng: stacked_boxes([CHEEZIT_SIZE] * 3),
    "stacked_aab": _stacked_aab,
    "mug": mug,
    "pitcher": pitcher,
    "drill": drill,
}
"""Shape factories by name, each taking a numpy Generator (ignored by the fixed shapes)."""


# --- helpers -----------------------------------------------------------------------------------


def _o3d_mesh(vertices: np.ndarray, triangles: np.ndarray) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.ascontiguousarray(vertices, dtype=np.float64)),
        o3d.utility.Vector3iVector(np.ascontiguousarray(triangles, dtype=np.int32)),
    )
    mesh.compute_vertex_normals()
    return mesh


def _positive(values, what: str, n: int) -> list[float]:
    out = [float(v) for v in np.ravel(values)]
    if len(out) != n or not all(np.isfinite(v) and v > 0 for v in out):
        raise ClaspError(f"{what} must be {n} positive numbers (m), got {values!r}")
    return out
