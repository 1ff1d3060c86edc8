"""The application layer: the recipe, the wiring of stages into the engine, and the command line.

The only layer that knows both the stage registry and the engine (`wiring`), and the only one
that reads a recipe (`recipe`). `cli` is the `deformgrasp` command.
"""
