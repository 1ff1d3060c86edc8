"""Reading source mesh files: one layer that ingest, watertight, parts and render share.

- `geometry.load_mesh`: the file's triangles as one mesh in its own units and face order (the
  geometry every geometric stage starts from), or a `BadInput` naming what is wrong.
- `visual.load_visual`: the file's visual as typed `VisualPart`s (geometry in the object frame,
  normals, UVs, one material each: a texture image or a colour), for the renderer.
- `materials`: how material and texture files are found and decoded (never outside the source
  root) and the one colour rule; `obj`: the fast tinyobjloader path for Wavefront OBJ.
"""
