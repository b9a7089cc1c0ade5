"""Vectorised ray casting of a spinning LiDAR against analytic primitives.

The rays form a (beam, azimuth column) grid. A primitive can only be hit by rays inside its
angular bounding box, so each primitive is paired with the rays of that sub-grid only (no
per-ray Python loops, no all-rays-by-all-primitives products). The pairs are intersected in one
batch per shape kind, the nearest hit per ray wins (this is what makes objects occlude each
other), and the road surface is intersected in closed form for every ray.

Returns follow the model of :mod:`dadt_ros.sensors`: a hit of reflectivity ``rho`` at incidence
``theta`` and range ``r`` returns when ``rho * cos(theta)**k / r**2`` clears the sensor's threshold
(with log-normal jitter so the cut-off is soft), survives random dropout (profile base rate plus the
material's own, e.g. glass and foliage), and gets Gaussian range noise. Intensity is
``gain * (rho * cos(theta)**k * speckle)**gamma``, quantised like the real sensor's channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dadt_ros.sensors import SensorProfile
from dadt_ros.sim.scene import KINDS, GroundModel, PartTable, Snapshot

TWO_PI = 2.0 * np.pi
#: Hit source codes per ray.
NO_HIT, GROUND_HIT = -1, 0
KIND_CODE = {kind: i + 1 for i, kind in enumerate(KINDS)}
#: Ground surface types.
ROAD, RAISED, CURB_ALONG_Y, CURB_ALONG_X = 0, 1, 2, 3
LINE_DASH_M = 3.0


class RayGrid:
    """Unit ray directions of one revolution of ``profile``; ray ``beam * columns + column``."""

    def __init__(self, profile: SensorProfile) -> None:
        self.profile = profile
        self.beams = profile.beams
        self.columns = profile.azimuth_steps
        self.elevation = np.radians(np.asarray(profile.elevations_deg, dtype=np.float64))
        self.step = TWO_PI / self.columns
        azimuth = np.arange(self.columns) * self.step
        cos_el, sin_el = np.cos(self.elevation), np.sin(self.elevation)
        self.dirs = np.stack(
            [
                np.outer(cos_el, np.cos(azimuth)).ravel(),
                np.outer(cos_el, np.sin(azimuth)).ravel(),
                np.repeat(sin_el, self.columns),
            ],
            -1,
        )
        self.size = self.beams * self.columns

    def ring(self, rays: np.ndarray) -> np.ndarray:
        """The beam (ring) of each ray index."""
        return rays // self.columns

    def azimuth(self, rays: np.ndarray) -> np.ndarray:
        """Azimuth of each ray in ``[-pi, pi)``."""
        return (rays % self.columns) * self.step - TWO_PI * (
            (rays % self.columns) * self.step >= np.pi
        )

    def candidate_pairs(
        self,
        az_lo: np.ndarray,
        az_hi: np.ndarray,
        el_lo: np.ndarray,
        el_hi: np.ndarray,
        full_circle: np.ndarray,
        skip: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(item, ray)`` for every ray whose direction lies inside item's angular box."""
        c_lo = np.ceil(az_lo / self.step).astype(np.int64)
        c_hi = np.floor(az_hi / self.step).astype(np.int64)
        c_lo[full_circle] = 0
        c_hi[full_circle] = self.columns - 1
        n_col = np.clip(c_hi - c_lo + 1, 0, self.columns)
        b_lo = np.searchsorted(self.elevation, el_lo, side="left")
        n_beam = np.clip(np.searchsorted(self.elevation, el_hi, side="right") - b_lo, 0, None)
        count = n_col * n_beam
        count[skip] = 0
        total = int(count.sum())
        item = np.repeat(np.arange(len(count)), count)
        local = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        per_col = n_beam[item]
        col = (c_lo[item] + local // per_col) % self.columns
        beam = b_lo[item] + local % per_col
        return item, beam * self.columns + col


def _elevation_span(z0: np.ndarray, z1: np.ndarray, d_min: np.ndarray, d_max: np.ndarray):
    lo = np.minimum(np.arctan2(z0, d_min), np.arctan2(z0, d_max))
    hi = np.maximum(np.arctan2(z1, d_min), np.arctan2(z1, d_max))
    return lo - 1e-6, hi + 1e-6


def box_angular_bounds(center: np.ndarray, half: np.ndarray, yaw: np.ndarray):
    """Azimuth/elevation bounds, full-circle flag and nearest BEV distance of oriented boxes."""
    cos, sin = np.cos(yaw), np.sin(yaw)
    sx = np.array([1.0, -1.0, -1.0, 1.0])
    sy = np.array([1.0, 1.0, -1.0, -1.0])
    lx, ly = sx * half[:, :1], sy * half[:, 1:2]
    corner_x = center[:, :1] + cos[:, None] * lx - sin[:, None] * ly
    corner_y = center[:, 1:2] + sin[:, None] * lx + cos[:, None] * ly
    mid = np.arctan2(center[:, 1], center[:, 0])
    rel = (np.arctan2(corner_y, corner_x) - mid[:, None] + np.pi) % TWO_PI - np.pi
    origin_x = -(center[:, 0] * cos + center[:, 1] * sin)
    origin_y = center[:, 0] * sin - center[:, 1] * cos
    gap_x = np.maximum(np.abs(origin_x) - half[:, 0], 0.0)
    gap_y = np.maximum(np.abs(origin_y) - half[:, 1], 0.0)
    d_min = np.hypot(gap_x, gap_y)
    d_max = np.sqrt(corner_x**2 + corner_y**2).max(1)
    el_lo, el_hi = _elevation_span(
        center[:, 2] - half[:, 2], center[:, 2] + half[:, 2], d_min, d_max
    )
    full = d_min <= 1e-9
    return mid + rel.min(1) - 1e-6, mid + rel.max(1) + 1e-6, el_lo, el_hi, full, d_min


def _round_bounds(center: np.ndarray, radius: np.ndarray, half_height: np.ndarray):
    dist = np.hypot(center[:, 0], center[:, 1])
    mid = np.arctan2(center[:, 1], center[:, 0])
    full = dist <= radius
    spread = np.arcsin(np.clip(radius / np.maximum(dist, 1e-9), 0.0, 1.0)) + 1e-6
    d_min = np.maximum(dist - radius, 0.0)
    el_lo, el_hi = _elevation_span(
        center[:, 2] - half_height, center[:, 2] + half_height, d_min, dist + radius
    )
    return mid - spread, mid + spread, el_lo, el_hi, full, d_min


def _angular_bounds(kind: str, table: PartTable):
    if kind == "box":
        return box_angular_bounds(table.center, table.size, table.yaw)
    radius = table.size[:, 0] if kind == "cyl" else table.size[:, :2].max(1)
    return _round_bounds(table.center, radius, table.size[:, 2])


def _hit_boxes(table: PartTable, item: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Entry distance of each (box, ray) pair, ``inf`` for a miss (slab method, box frame)."""
    cos, sin = np.cos(table.yaw), np.sin(table.yaw)
    c = table.center
    origin = np.stack(
        [-(c[:, 0] * cos + c[:, 1] * sin), c[:, 0] * sin - c[:, 1] * cos, -c[:, 2]], -1
    )
    cos, sin, origin, half = cos[item], sin[item], origin[item], table.size[item]
    local = (d[:, 0] * cos + d[:, 1] * sin, d[:, 1] * cos - d[:, 0] * sin, d[:, 2])
    t_near = np.full(len(item), -np.inf)
    t_far = np.full(len(item), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            inv = 1.0 / local[axis]
            t1 = (-half[:, axis] - origin[:, axis]) * inv
            t2 = (half[:, axis] - origin[:, axis]) * inv
            t_near = np.maximum(t_near, np.minimum(t1, t2))
            t_far = np.minimum(t_far, np.maximum(t1, t2))
    return np.where((t_near <= t_far) & (t_near > 0.0), t_near, np.inf)


def _hit_cylinders(table: PartTable, item: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Vertical cylinders: the side, or the top cap when looking down on it."""
    c, r, half = table.center[item], table.size[item, 0], table.size[item, 2]
    top = c[:, 2] + half
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = d[:, 0] * c[:, 0] + d[:, 1] * c[:, 1]
    disc = b * b - a * (c[:, 0] ** 2 + c[:, 1] ** 2 - r * r)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (b - np.sqrt(disc)) / a
        z = t_side * d[:, 2]
        side_ok = (disc >= 0) & (t_side > 0) & (z >= top - 2 * half) & (z <= top)
        t_cap = top / d[:, 2]
        cap_ok = (t_cap > 0) & (
            (t_cap * d[:, 0] - c[:, 0]) ** 2 + (t_cap * d[:, 1] - c[:, 1]) ** 2 <= r * r
        )
    return np.minimum(np.where(side_ok, t_side, np.inf), np.where(cap_ok, t_cap, np.inf))


def _hit_ellipsoids(table: PartTable, item: np.ndarray, d: np.ndarray) -> np.ndarray:
    radii = table.size[item]
    o = -table.center[item] / radii
    ds = d / radii
    a = (ds * ds).sum(1)
    b = (o * ds).sum(1)
    disc = b * b - a * ((o * o).sum(1) - 1.0)
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / a
    return np.where((disc >= 0) & (t > 0), t, np.inf)


HIT = {"box": _hit_boxes, "cyl": _hit_cylinders, "ell": _hit_ellipsoids}


def _ground_hits(ground: GroundModel, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of every ray on road, raised sidewalk or curb face: (t, surface type)."""
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    quad = ground.a3 * dx * dx
    lin = ground.a1 * dx + ground.a2 * dy - dz
    y_lo, y_hi = ground.road_y
    best = np.full(len(d), np.inf)
    surface = np.full(len(d), -1, dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        for offset, kind in ((0.0, ROAD), (ground.curb, RAISED)):
            const = ground.a0 + offset
            # Root of quad t^2 + lin t + const = 0 nearest zero, stable as quad -> 0.
            t = -2.0 * const / (lin + np.sqrt(lin * lin - 4.0 * quad * const))
            on_road = ground.on_road(t * dx, t * dy)
            ok = (t > 0) & (on_road if kind == ROAD else ~on_road) & (t < best)
            best = np.where(ok, t, best)
            surface[ok] = kind
        # Curb faces: planes y = const along the road, x = const along a cross street.
        planes = [(1, y_lo), (1, y_hi)]
        if ground.cross_x is not None:
            planes += [(0, ground.cross_x[0]), (0, ground.cross_x[1])]
        for axis, value in planes:
            t = value / d[:, axis]
            x, y = t * dx, t * dy
            z_road = ground.a0 + ground.a1 * x + ground.a2 * y + ground.a3 * x * x
            z = t * dz
            ok = (t > 0) & (z >= z_road) & (z <= z_road + ground.curb) & (t < best)
            if axis == 1 and ground.cross_x is not None:
                ok &= (x < ground.cross_x[0]) | (x > ground.cross_x[1])
            if axis == 0:
                ok &= (y < y_lo) | (y > y_hi)
            best = np.where(ok, t, best)
            surface[ok] = CURB_ALONG_Y if axis == 1 else CURB_ALONG_X
    return best, surface


@dataclass
class Scan:
    """One simulated revolution.

    ``points`` float32 (N, 4) with intensity normalised 0..1, ``ring`` and ``ray`` per point,
    ``owner`` the label index of the surface each point came from (-1: background);
    ``alone_keys`` the sorted unique ``owner * grid.size + ray`` of every ray that would hit a
    labelled object if it were alone in the scene, ``visible_rays`` per label the rays whose first
    hit is that object (before dropout and range limits).
    """

    points: np.ndarray
    ring: np.ndarray
    ray: np.ndarray
    owner: np.ndarray
    alone_keys: np.ndarray
    visible_rays: np.ndarray
    ground_points: int


def cast(snapshot: Snapshot, grid: RayGrid, rng: np.random.Generator) -> Scan:
    """Cast every ray of ``grid`` into ``snapshot`` and apply the sensor's return model."""
    profile = grid.profile
    dirs = grid.dirs
    t_best, surface = _ground_hits(snapshot.ground, dirs)
    code = np.where(np.isfinite(t_best), GROUND_HIT, NO_HIT).astype(np.int8)
    prim = np.full(grid.size, -1, dtype=np.int64)

    rays, ts, codes, items, owners = [], [], [], [], []
    for kind in KINDS:
        table = snapshot.parts.get(kind)
        if table is None or len(table) == 0:
            continue
        az_lo, az_hi, el_lo, el_hi, full, d_min = _angular_bounds(kind, table)
        item, ray = grid.candidate_pairs(
            az_lo, az_hi, el_lo, el_hi, full, d_min > profile.max_range
        )
        t = HIT[kind](table, item, dirs[ray])
        hit = np.isfinite(t)
        rays.append(ray[hit])
        ts.append(t[hit])
        items.append(item[hit])
        codes.append(np.full(int(hit.sum()), KIND_CODE[kind], dtype=np.int8))
        owners.append(table.owner[item[hit]])
    n_labels = len(snapshot.boxes)
    alone_keys = np.zeros(0, dtype=np.int64)
    if rays:
        ray_all, t_all = np.concatenate(rays), np.concatenate(ts)
        owner_all = np.concatenate(owners)
        np.minimum.at(t_best, ray_all, t_all)
        win = t_all == t_best[ray_all]
        code[ray_all[win]] = np.concatenate(codes)[win]
        prim[ray_all[win]] = np.concatenate(items)[win]
        labelled = owner_all >= 0
        alone_keys = np.unique(owner_all[labelled] * grid.size + ray_all[labelled])

    hit_rays = np.flatnonzero(code != NO_HIT)
    t = t_best[hit_rays]
    d = dirs[hit_rays]
    point = d * t[:, None]
    hit_code = code[hit_rays]
    normal = np.zeros_like(point)
    reflect = np.zeros(len(hit_rays))
    drop = np.zeros(len(hit_rays))
    noise = np.zeros(len(hit_rays))
    owner = np.full(len(hit_rays), -1, dtype=np.int64)

    on_ground = hit_code == GROUND_HIT
    _ground_shading(
        snapshot.ground, point[on_ground], surface[hit_rays[on_ground]], normal, reflect, on_ground
    )
    for kind in KINDS:
        sel = np.flatnonzero(hit_code == KIND_CODE[kind])
        if len(sel) == 0:
            continue
        table = snapshot.parts[kind]
        idx = prim[hit_rays[sel]]
        normal[sel] = _normals(kind, table, idx, point[sel])
        reflect[sel] = table.reflect[idx]
        drop[sel] = table.drop[idx]
        noise[sel] = table.noise[idx]
        owner[sel] = table.owner[idx]
    visible_rays = np.bincount(owner[owner >= 0], minlength=n_labels)[:n_labels]

    cos_inc = np.abs((normal * d).sum(1))
    response = reflect * cos_inc**profile.incidence_exponent
    threshold = profile.reference_reflectivity / profile.reference_range**2
    jitter = np.exp(rng.normal(0.0, 0.3, len(t)))
    keep = (
        (response / np.maximum(t, 1e-6) ** 2 >= threshold * jitter)
        & (t <= profile.max_range)
        & (t >= profile.min_range)
        & (rng.random(len(t)) >= profile.dropout + drop)
    )
    sigma = np.sqrt(profile.range_noise**2 + noise**2)
    rng_noise = rng.normal(0.0, 1.0, len(t)) * sigma
    keep_idx = np.flatnonzero(keep)
    r = t[keep_idx] + rng_noise[keep_idx]
    xyz = d[keep_idx] * r[:, None]
    speckle = np.exp(rng.normal(0.0, profile.intensity_speckle, len(keep_idx)))
    intensity = profile.intensity_gain * (response[keep_idx] * speckle) ** profile.intensity_gamma
    if profile.intensity_step > 0:
        intensity = np.round(intensity / profile.intensity_step) * profile.intensity_step
    intensity = np.clip(intensity, 0.0, 1.0)
    points = np.concatenate([xyz, intensity[:, None]], 1).astype(np.float32)
    kept_rays = hit_rays[keep_idx]
    return Scan(
        points=points,
        ring=grid.ring(kept_rays),
        ray=kept_rays,
        owner=owner[keep_idx],
        alone_keys=alone_keys,
        visible_rays=visible_rays,
        ground_points=int(on_ground[keep_idx].sum()),
    )


def _ground_shading(
    ground: GroundModel,
    point: np.ndarray,
    surface: np.ndarray,
    normal: np.ndarray,
    reflect: np.ndarray,
    mask: np.ndarray,
) -> None:
    """Fill normals and reflectivity of ground hits (road with lane lines, sidewalks, curbs)."""
    x, y = point[:, 0], point[:, 1]
    n = np.stack(
        [-(ground.a1 + 2.0 * ground.a3 * x), np.full_like(x, -ground.a2), np.ones_like(x)], -1
    )
    # Curb faces are vertical and face the sensor.
    for code, axis, coord in ((CURB_ALONG_Y, 1, y), (CURB_ALONG_X, 0, x)):
        face = surface == code
        n[face] = 0.0
        n[face, axis] = -np.sign(coord[face])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rho = np.where(surface == ROAD, ground.asphalt, ground.concrete)
    for line_y, half_width, dashed in ground.lines:
        on_line = (surface == ROAD) & (np.abs(y - line_y) <= half_width)
        if dashed:
            on_line &= ((x + ground.dash_phase) % (2 * LINE_DASH_M)) < LINE_DASH_M
        rho = np.where(on_line, 0.6, rho)
    normal[mask] = n
    reflect[mask] = rho


def _normals(kind: str, table: PartTable, idx: np.ndarray, point: np.ndarray) -> np.ndarray:
    c = table.center[idx]
    rel = point - c
    size = table.size[idx]
    if kind == "box":
        cos, sin = np.cos(table.yaw[idx]), np.sin(table.yaw[idx])
        local = np.stack(
            [rel[:, 0] * cos + rel[:, 1] * sin, rel[:, 1] * cos - rel[:, 0] * sin, rel[:, 2]], -1
        )
        face = np.argmax(np.abs(local) / size, axis=1)
        sign = np.sign(local[np.arange(len(local)), face])
        n_local = np.zeros_like(local)
        n_local[np.arange(len(local)), face] = sign
        return np.stack(
            [
                n_local[:, 0] * cos - n_local[:, 1] * sin,
                n_local[:, 0] * sin + n_local[:, 1] * cos,
                n_local[:, 2],
            ],
            -1,
        )
    if kind == "cyl":
        on_cap = rel[:, 2] >= size[:, 2] - 1e-7
        n = np.stack([rel[:, 0], rel[:, 1], np.zeros(len(rel))], -1)
        n[on_cap] = (0.0, 0.0, 1.0)
    else:
        n = rel / size**2
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
