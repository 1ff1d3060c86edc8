"""The lowest layer: the one seeding rule, stable hashes, and small utilities every layer may use.

Imports nothing from the rest of deformgrasp (the import-linter contract in pyproject.toml
checks it), so geometry, sources, stages, the engine and training all share one rule for
seeds, splits and shards.
"""
