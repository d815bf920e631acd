"""Pure geometry: imprecision regions, invariant hulls, CPIH safe regions, depth, safe points."""

from cpih_net.geometry.regions import Ball, Box, Point, Polytope, Region

__all__ = ["Ball", "Box", "Point", "Polytope", "Region"]
