"""Layer 1, core: errors, typed config, atomic writes, geometry, camera, vehicle, ontology.

Imports nothing else of terrainrisk (layer order: core < io < terrain < learn < eval; sim above io).
"""
