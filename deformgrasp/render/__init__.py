"""Headless rendering of an object's visual: the pybullet renderer, the view cameras and the PNG codecs.

- `bullet`: one pybullet DIRECT client per process (TinyRenderer or EGL), a `Scene` of visual
  parts, one exact OpenCV camera per `getCameraImage` call;
- `views`: the cameras of an object's views (placement, clip planes, lighting);
- `png`: the fast PNG writers the render stage uses and their reader;
- `decode`: a `renders` row back as arrays (`decode_view`).
Knows nothing of rows beyond `decode`'s reading of one, nor of stages or files other than textures.
"""
