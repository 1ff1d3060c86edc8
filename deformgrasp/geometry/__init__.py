"""Pure geometry: numpy/trimesh functions with documented shapes, no tables and no files.

Stage modules call these; tests and benchmarks call them directly.
"""
