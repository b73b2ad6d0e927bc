"""Automatic named sub-formulas (STL text) for obstacles and map regions.

For a point-model ego centre ``(x, y)`` and the ego's circumscribed radius ``r``:

- ``in_ID``: the centre is inside obstacle ``ID``'s inflated box (signals ``ID_xlb`` ...).
  ``not in_ID`` guarantees that the ego rectangle does not touch the obstacle.
- ``in_REGION``: the centre is inside the region grown by ``r`` (each half-plane shifted out by
  ``r``), so ``not in_REGION`` guarantees that the ego footprint stays out of the region.
- ``inside_REGION``: the centre is inside the region shrunk by ``r``, so the whole footprint is
  inside the region ("stay in").

Region predicates use numeric constants (static geometry); half-plane normals have unit length,
so robustness is in metres.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import shapely


def _num(value: float) -> str:
    text = f"{round(float(value), 6):.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def halfplanes(polygon: shapely.Polygon) -> np.ndarray:
    """Rows ``(a, b, c)`` with unit ``(a, b)``: the convex polygon is ``a x + b y <= c`` for all."""
    ring = np.asarray(shapely.orient_polygons(polygon).exterior.coords)
    edges = np.diff(ring, axis=0)
    normals = np.column_stack([edges[:, 1], -edges[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum("ij,ij->i", normals, ring[:-1])
    return np.column_stack([normals, offsets])


def _halfplane_text(a: float, b: float, c: float) -> str:
    if abs(b) < 1e-12:
        return f"x < {_num(c / a)}" if a > 0 else f"x > {_num(c / a)}"
    if abs(a) < 1e-12:
        return f"y < {_num(c / b)}" if b > 0 else f"y > {_num(c / b)}"
    sign = "-" if b < 0 else "+"
    return f"{_num(a)} * x {sign} {_num(abs(b))} * y < {_num(c)}"


def region_formula(polygon: shapely.Polygon, grow: float) -> str:
    """Centre inside the convex polygon with every half-plane shifted outwards by ``grow``."""
    rows = halfplanes(polygon)
    return " and ".join(f"({_halfplane_text(a, b, c + grow)})" for a, b, c in rows)


def obstacle_formula(obstacle_id: str) -> str:
    return (
        f"(x > {obstacle_id}_xlb) and (x < {obstacle_id}_xub) and "
        f"(y > {obstacle_id}_ylb) and (y < {obstacle_id}_yub)"
    )


def automatic_definitions(
    obstacle_ids: Iterable[str], regions: Mapping[str, shapely.Polygon], radius: float
) -> dict[str, str]:
    """``in_ID`` per obstacle, ``in_REGION`` and ``inside_REGION`` per region."""
    out = {f"in_{oid}": obstacle_formula(oid) for oid in obstacle_ids}
    for name, polygon in regions.items():
        out[f"in_{name}"] = region_formula(polygon, radius)
        out[f"inside_{name}"] = region_formula(polygon, -radius)
    return out
