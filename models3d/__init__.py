"""Geometry of the localisation models: ELMA's frames now, meshes and poses as they come."""
