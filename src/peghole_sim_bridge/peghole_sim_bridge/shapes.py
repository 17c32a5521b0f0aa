"""Peg and hole geometry: outlines from config, clearance offsets, convex decompositions.

MuJoCo collides convex geoms only (a mesh is replaced by its convex hull), so a hole is built
from convex pieces: each hole edge plus its radial projection onto an outer outline gives a
convex quadrilateral, extruded into a prism. This works for any hole outline that is
star-shaped about its centre, which covers the paper's five shapes. A non-convex peg (the
star) is split into convex fan pieces (kites where they are convex, triangles otherwise).
All lengths here are metres; the config gives millimetres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

DEFAULT_SHAPES_YAML = Path(__file__).resolve().parents[3] / "config" / "shapes.yaml"


@dataclass(frozen=True)
class ShapeSpec:
    """A peg/hole pair.

    Attributes
    ----------
    name : str
    peg_outline : ndarray, shape (N, 2)
        Peg cross-section in the peg (tool) frame, counter-clockwise, metres, star-shaped
        about the origin.
    clearance : float
        Total clearance (hole width minus peg width), metres; each side gets half.
    depth : float
        Hole depth, metres.
    peg_length : float
        Length of the peg below the gripper fingers, metres.
    """

    name: str
    peg_outline: np.ndarray
    clearance: float = 0.2e-3
    depth: float = 0.020
    peg_length: float = 0.050
    plate_margin: float = 0.035
    plate_thickness_below: float = 0.005

    def __post_init__(self):
        outline = np.asarray(self.peg_outline, dtype=float)
        if outline.ndim != 2 or outline.shape[1] != 2 or outline.shape[0] < 3:
            raise ValueError(f"shape {self.name!r}: peg_outline must have shape (N>=3, 2), got {outline.shape}")
        if not np.all(np.isfinite(outline)):
            raise ValueError(f"shape {self.name!r}: peg_outline has non-finite values")
        if signed_area(outline) < 0:
            outline = outline[::-1].copy()
        if not is_star_shaped_about_origin(outline):
            raise ValueError(f"shape {self.name!r}: outline must be star-shaped about its origin")
        for attr in ("clearance", "depth", "peg_length"):
            if not (getattr(self, attr) > 0):
                raise ValueError(f"shape {self.name!r}: {attr} must be positive, got {getattr(self, attr)}")
        if self.depth >= self.peg_length:
            raise ValueError(f"shape {self.name!r}: depth {self.depth} must be less than peg_length {self.peg_length}")
        object.__setattr__(self, "peg_outline", outline)

    @property
    def hole_outline(self) -> np.ndarray:
        """Hole outline in the hole frame (z up), shape (N, 2).

        The peg frame points down (tool z = -hole z, tool y = -hole y at zero yaw), so the
        peg outline is mirrored in y before being offset outward by clearance / 2.
        """
        mirrored = self.peg_outline * np.array([1.0, -1.0])
        mirrored = mirrored[::-1]  # mirroring flips orientation; keep counter-clockwise
        return offset_polygon(mirrored, self.clearance / 2)

    @property
    def peg_radius(self) -> float:
        """Largest distance from the peg axis to its outline."""
        return float(np.max(np.linalg.norm(self.peg_outline, axis=1)))

    @property
    def vertex_azimuths(self) -> np.ndarray:
        """Azimuth (rad) of each hole-outline vertex in the hole frame, shape (N,)."""
        h = self.hole_outline
        return np.arctan2(h[:, 1], h[:, 0])


def signed_area(poly: np.ndarray) -> float:
    """Shoelace area, positive for counter-clockwise polygons."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def is_star_shaped_about_origin(poly: np.ndarray) -> bool:
    """True when every edge is seen counter-clockwise from the origin (origin in the kernel)."""
    cross = poly[:, 0] * np.roll(poly[:, 1], -1) - poly[:, 1] * np.roll(poly[:, 0], -1)
    return bool(np.all(cross > 0))


def signed_distance(poly: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance from each point to the polygon boundary, positive inside, shape (M,).

    Parameters
    ----------
    poly : ndarray, shape (N, 2)
    points : ndarray, shape (M, 2)
    """
    points = np.atleast_2d(points)
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    # Distance to every edge segment.
    t = np.clip(((points[:, None, :] - a[None]) * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)
    # Inside test by ray crossing (works for any simple polygon).
    x, y = points[:, 0:1], points[:, 1:2]
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xcross = a[None, :, 0] + (y - a[None, :, 1]) * ab[None, :, 0] / ab[None, :, 1]
    inside = (np.sum(cond & (x < xcross), axis=1) % 2) == 1
    return np.where(inside, dist, -dist)


def lowest_vertex_depth(outline3: np.ndarray, rotation: np.ndarray, position: np.ndarray, surface_z: float) -> float:
    """How far the lowest vertex of a posed peg outline is below a horizontal surface (m, < 0 above).

    Parameters
    ----------
    outline3 : ndarray, shape (N, 3)
        The peg's bottom outline in the TCP frame (z = 0).
    rotation : ndarray, shape (3, 3)
        TCP orientation (world).
    position : ndarray, shape (3,)
        TCP position (world).
    surface_z : float
        Height of the surface (world), e.g. the plate's top.
    """
    # Only the heights matter: the third row of the rotation (one product instead of the whole pose).
    heights = outline3 @ rotation[2] + position[2]
    return float(surface_z - heights.min())


def offset_polygon(poly: np.ndarray, distance: float) -> np.ndarray:
    """Offset a counter-clockwise polygon outward by ``distance`` (intersect offset edge lines).

    Returns
    -------
    ndarray, shape (N, 2)
    """
    n = len(poly)
    out = np.empty_like(poly)
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)  # outward for CCW
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    for i in range(n):
        # Vertex i joins edge i-1 and edge i; intersect the two offset lines.
        n0, n1 = normals[i - 1], normals[i]
        p0 = poly[i] + distance * n0
        p1 = poly[i] + distance * n1
        d0, d1 = edges[i - 1], edges[i]
        A = np.array([d0, -d1]).T
        if abs(np.linalg.det(A)) < 1e-12:  # collinear edges: the offset is a plain shift
            out[i] = p0
        else:
            t = np.linalg.solve(A, p1 - p0)
            out[i] = p0 + t[0] * d0
    return out


def _is_convex(poly: np.ndarray) -> bool:
    e = np.roll(poly, -1, axis=0) - poly
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool(np.all(cross > -1e-12))


def axis_aligned_rectangle(poly: np.ndarray) -> tuple[float, float] | None:
    """Half sizes (hx, hy) when ``poly`` is an axis-aligned rectangle centred on the origin.

    Rectangles get box primitives: box-box collisions cost a fraction of mesh-mesh ones.
    """
    if len(poly) != 4:
        return None
    hx, hy = np.abs(poly).max(axis=0)
    corners = {(round(float(np.sign(x)), 0), round(float(np.sign(y)), 0)) for x, y in poly}
    if len(corners) == 4 and np.allclose(np.abs(poly), [hx, hy], atol=1e-9):
        return float(hx), float(hy)
    return None


def hole_pieces(spec: ShapeSpec) -> list[np.ndarray]:
    """Convex 2-D pieces whose union is the plate minus the hole, in the hole frame.

    One piece per hole edge: the edge and its radial projection onto an outer circle. The
    seams between pieces lie on rays through the hole's corners, never inside a wall: a
    seam in a wall is a non-physical internal face that a peg corner pressed near it can be
    pushed out through. The outer radius is chosen so the plate extends at least
    ``peg_radius + plate_margin`` from the centre in every direction.

    Returns
    -------
    list of ndarray, each shape (4, 2)
    """
    hole = spec.hole_outline
    nxt = np.roll(hole, -1, axis=0)
    spans = np.abs(np.angle((nxt[:, 0] + 1j * nxt[:, 1]) / (hole[:, 0] + 1j * hole[:, 1])))
    if spans.max() >= np.pi * 0.9:
        raise ValueError(f"shape {spec.name!r}: a hole edge spans {np.degrees(spans.max()):.0f} degrees about the centre")
    r_out = (spec.peg_radius + spec.plate_margin) / np.cos(spans.max() / 2)
    pieces = []
    for i in range(len(hole)):
        a, b = hole[i], nxt[i]
        quad = np.array([a, a / np.linalg.norm(a) * r_out, b / np.linalg.norm(b) * r_out, b])
        if signed_area(quad) < 0:
            quad = quad[::-1]
        if not _is_convex(quad):
            raise ValueError(f"shape {spec.name!r}: hole piece {i} is not convex; the outline is not star-shaped enough")
        pieces.append(quad)
    return pieces


def plate_radius(spec: ShapeSpec) -> float:
    """Radius of the circle through the plate's outer corners (m)."""
    return float(max(np.linalg.norm(q, axis=1).max() for q in hole_pieces(spec)))


def peg_pieces(spec: ShapeSpec) -> list[np.ndarray]:
    """Convex 2-D pieces whose union is the peg outline (peg frame).

    A convex outline is one piece; otherwise fan triangles about the origin are merged
    greedily into the largest convex pieces (kites for a star).
    """
    outline = spec.peg_outline
    if _is_convex(outline):
        return [outline]
    n = len(outline)
    # Start the fan at a vertex after which merging works out evenly (the star's valleys).
    radii = np.linalg.norm(outline, axis=1)
    start = int(np.argmin(radii))
    pieces, current = [], [np.zeros(2), outline[start]]
    for k in range(1, n + 1):
        v = outline[(start + k) % n]
        candidate = np.array(current + [v])
        if len(current) >= 3 and not _is_convex(candidate):
            pieces.append(np.array(current))
            current = [np.zeros(2), current[-1], v]
        else:
            current.append(v)
    pieces.append(np.array(current))
    return pieces


def regular_polygon(sides: int, circumradius: float, rotation: float = 0.0) -> np.ndarray:
    ang = rotation + 2 * np.pi * np.arange(sides) / sides
    return circumradius * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def star_polygon(points: int, outer_radius: float, inner_radius: float, rotation: float = 0.0) -> np.ndarray:
    ang = rotation + np.pi * np.arange(2 * points) / points
    r = np.where(np.arange(2 * points) % 2 == 0, outer_radius, inner_radius)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)


def _outline_from_entry(name: str, entry: dict) -> np.ndarray:
    mm = 1e-3
    if "polygon_mm" in entry:
        return np.asarray(entry["polygon_mm"], dtype=float) * mm
    if "regular" in entry:
        r = entry["regular"]
        return regular_polygon(int(r["sides"]), float(r["circumradius_mm"]) * mm, np.radians(r.get("rotation_deg", 0.0)))
    if "star" in entry:
        s = entry["star"]
        return star_polygon(int(s["points"]), float(s["outer_radius_mm"]) * mm, float(s["inner_radius_mm"]) * mm,
                            np.radians(s.get("rotation_deg", 0.0)))
    raise ValueError(f"shape {name!r}: needs one of polygon_mm, regular, star")


@dataclass
class ShapeCatalogue:
    """All shapes of a shapes YAML file, by name."""

    shapes: dict[str, ShapeSpec] = field(default_factory=dict)

    @classmethod
    def from_yaml(cls, path: str | Path = DEFAULT_SHAPES_YAML) -> "ShapeCatalogue":
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"shapes file not found: {path}")
        doc = yaml.safe_load(path.read_text()) or {}
        defaults = doc.get("defaults", {})
        shapes = {}
        for name, entry in (doc.get("shapes") or {}).items():
            merged = {**defaults, **entry}
            shapes[name] = ShapeSpec(
                name=name,
                peg_outline=_outline_from_entry(name, merged),
                clearance=float(merged.get("clearance_mm", 0.2)) * 1e-3,
                depth=float(merged.get("depth_mm", 20.0)) * 1e-3,
                peg_length=float(merged.get("peg_length_mm", 50.0)) * 1e-3,
            )
        if not shapes:
            raise ValueError(f"{path}: no shapes defined")
        return cls(shapes)

    def __getitem__(self, name: str) -> ShapeSpec:
        if name not in self.shapes:
            raise ValueError(f"unknown shape {name!r}; known: {', '.join(self.shapes)}")
        return self.shapes[name]

    def names(self) -> list[str]:
        return list(self.shapes)
