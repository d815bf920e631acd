"""Pure geometry: imprecision regions, invariant hulls, CPIH safe regions, depth, safe points.

Everything here is a pure function over numpy arrays (numpy and scipy only).
"""

from cpih_net.geometry.boxes import cpih_region_of_boxes, cpih_regions_of_boxes
from cpih_net.geometry.depth import region_depth
from cpih_net.geometry.distance import distance_region
from cpih_net.geometry.hulls import cpih_region, invariant_hull
from cpih_net.geometry.polytope import ConvexPolytope, default_tolerance
from cpih_net.geometry.regions import Ball, Box, Point, Polytope, Region
from cpih_net.geometry.safepoint import (
    SAFE_POINT_RULES,
    DeepestPoint,
    SafePointRule,
    choose_point,
    deepest_point,
    safe_point,
)
from cpih_net.geometry.tukey import centerpoint_region, tukey_depth, tukey_region

__all__ = [
    "SAFE_POINT_RULES",
    "Ball",
    "Box",
    "ConvexPolytope",
    "DeepestPoint",
    "Point",
    "Polytope",
    "Region",
    "SafePointRule",
    "centerpoint_region",
    "choose_point",
    "cpih_region",
    "cpih_region_of_boxes",
    "cpih_regions_of_boxes",
    "deepest_point",
    "default_tolerance",
    "distance_region",
    "invariant_hull",
    "region_depth",
    "safe_point",
    "tukey_depth",
    "tukey_region",
]
