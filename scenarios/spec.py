"""Automatic named sub-formulas (STL text) for obstacles and map regions.

The ego footprint is covered by discs of radius ``r`` whose centres are the signals
``(x_discj, y_discj)`` (see ``scenarios.model.Ego``):

- ``in_ID``: some disc centre is inside obstacle ``ID``'s box grown by ``r`` (signals
  ``ID_xlb`` ...). ``not in_ID`` (every centre outside) guarantees that no disc, hence no part
  of the ego rectangle, touches the obstacle.
- ``in_REGION``: some disc centre is inside the region grown by ``r`` (each half-plane shifted
  out by ``r``), so ``not in_REGION`` guarantees that the ego footprint stays out of the region.
- ``inside_REGION``: every disc centre is inside the region shrunk by ``r``, so every disc and
  the whole footprint are inside the region ("stay in").

Region predicates use numeric constants (static geometry); half-plane normals have unit length,
so robustness is in metres.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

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


def _halfplane_text(a: float, b: float, c: float, x: str, y: str) -> str:
    if abs(b) < 1e-12:
        return f"{x} < {_num(c / a)}" if a > 0 else f"{x} > {_num(c / a)}"
    if abs(a) < 1e-12:
        return f"{y} < {_num(c / b)}" if b > 0 else f"{y} > {_num(c / b)}"
    sign = "-" if b < 0 else "+"
    return f"{_num(a)} * {x} {sign} {_num(abs(b))} * {y} < {_num(c)}"


def region_formula(polygon: shapely.Polygon, grow: float, point: tuple[str, str]) -> str:
    """The point (signal names ``(x, y)``) is inside the convex polygon with every half-plane
    shifted outwards by ``grow``."""
    rows = halfplanes(polygon)
    return " and ".join(f"({_halfplane_text(a, b, c + grow, *point)})" for a, b, c in rows)


def obstacle_formula(obstacle_id: str, point: tuple[str, str]) -> str:
    """The point (signal names ``(x, y)``) is inside the obstacle's grown box."""
    x, y = point
    return (
        f"({x} > {obstacle_id}_xlb) and ({x} < {obstacle_id}_xub) and "
        f"({y} > {obstacle_id}_ylb) and ({y} < {obstacle_id}_yub)"
    )


def _any(terms: list[str]) -> str:
    return " or ".join(f"({t})" for t in terms) if len(terms) > 1 else terms[0]


def _all(terms: list[str]) -> str:
    return " and ".join(f"({t})" for t in terms) if len(terms) > 1 else terms[0]


def automatic_definitions(
    obstacle_ids: Iterable[str],
    regions: Mapping[str, shapely.Polygon],
    discs: Sequence[tuple[str, str]],
    radius: float,
) -> dict[str, str]:
    """``in_ID`` per obstacle, ``in_REGION`` and ``inside_REGION`` per region, for the ego's
    cover discs of ``radius`` centred at the signal pairs ``discs``."""
    out = {f"in_{oid}": _any([obstacle_formula(oid, d) for d in discs]) for oid in obstacle_ids}
    for name, polygon in regions.items():
        out[f"in_{name}"] = _any([region_formula(polygon, radius, d) for d in discs])
        out[f"inside_{name}"] = _all([region_formula(polygon, -radius, d) for d in discs])
    return out
