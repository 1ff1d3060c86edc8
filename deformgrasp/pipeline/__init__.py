"""The runner: work units, sharding, run state and resume, executors, merging, validation.

Knows nothing of geometry: it moves object ids, Arrow tables and files.
"""
