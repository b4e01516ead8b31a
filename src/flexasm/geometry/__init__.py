"""SE(3) math, meshes and parametric parts. Imports nothing else of flexasm."""
