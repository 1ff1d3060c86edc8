"""`renders`: one row per rendered view of an object (RGB, depth, mask PNGs and the exact camera)."""
import pyarrow as pa

from .arrow import f64, i32, mat3, mat4, string
from .table import TableSchema, column, image_column

SCHEMA = TableSchema(
    name="renders",
    version=2,
    doc="Multi-view renders of each object's source mesh (with its textures), placed in the object frame. "
        "rgb, depth and mask are Hugging Face Image structs: `datasets` gives PIL images; pyarrow and pandas "
        "give {'bytes': PNG, 'path': file name}. Decode a row with deformgrasp.render.decode.decode_view(row); "
        "back-project depth with deformgrasp.render.decode.back_project.",
    key=("object_id", "view"),
    columns=[
        column("object_id", string, "the object rendered"),
        column("view", i32, "view index 0..n-1 within the object"),
        image_column("rgb", "RGB PNG (H, W, 3) 8-bit; background pixels set to the stage's background_rgb"),
        image_column("depth", "16-bit greyscale PNG (H, W): z-depth (camera z, along the optical axis, not "
                     "ray length) in units of 0.1 mm, i.e. metres = value * 1e-4; 0 = no surface", "1e-4 m"),
        image_column("mask", "1-bit greyscale PNG (H, W): 1 (white) where the object is seen, 0 elsewhere"),
        column("intrinsics", mat3, "K (3, 3) in pixels, OpenCV: u = fx x/z + cx, pixel centres at integers "
               "(image centre ((W-1)/2, (H-1)/2))", "px"),
        column("extrinsics", mat4, "T (4, 4) world(object frame)-to-camera, OpenCV camera axes x right, y down, "
               "z forward: x_cam = T @ [x_obj, 1]", "m"),
        column("azimuth_deg", f64, "camera azimuth about the up axis", "deg"),
        column("elevation_deg", f64, "camera elevation above the plane normal to the up axis", "deg"),
        column("distance", f64, "camera centre to the look-at point: the bbox centre of the meshes row (the object-frame origin)", "m"),
        column("width", i32, "image width W", "px"),
        column("height", i32, "image height H", "px"),
        column("renderer", string, "renderer that made the image: tiny (pybullet TinyRenderer, CPU) or egl (OpenGL through EGL: a GPU, or Mesa software)"),
        column("warnings", pa.list_(string), "non-fatal problems of this object's render (missing textures, "
               "fallbacks), the same for every view of the object"),
    ],
    notes="Camera: OpenCV (x right, y down, z forward); extrinsics map object-frame points (metres, "
          "object = source*scale+offset, see the meshes table) into the camera. Up axis is z, or y for "
          "ShapeNet sources (stage param up_axis). Depth PNG: uint16, metres = value*1e-4, z-depth, 0 = none. "
          "Lighting and background are the stage's parameters (recorded in the run's parameter hash).",
)
