"""`meshes`: one watertight, metric, object-frame mesh per object (written by the watertight stage)."""
from .arrow import f32, f64, fixed, i32, i64, ragged, string, vec3
from .table import TableSchema, column

SCHEMA = TableSchema(
    name="meshes",
    version=2,
    doc="The closed solid every later stage uses: manifold, consistently wound, positive volume "
        "(trimesh is_volume and accepted by manifold3d), in metres in the object frame.",
    columns=[
        column("object_id", string, "the object (key into objects)"),
        column("vertices", ragged(f32, 3), "(V, 3) vertex positions, object frame", "m"),
        column("faces", ragged(i32, 3), "(F, 3) vertex indices per triangle, counter-clockwise seen from outside"),
        column("volume", f64, "enclosed volume", "m^3"),
        column("area", f64, "surface area", "m^2"),
        column("extents", vec3, "(3,) axis-aligned bbox side lengths, object frame", "m"),
        column("scale", f64, "metres per source unit: object = source * scale + offset", "m/source unit"),
        column("offset", fixed(f64, 3), "(3,) translation of that map; puts the bbox centre at the origin", "m"),
        column("method", string, "already_closed | closed_union | hair_gap_union | *_decimated | flood_fill_<resolution>"),
        column("resolution", i32, "flood-fill grid cells along the longest side; 0 when the input was kept"),
        column("fidelity", f64, "mean distance from source-surface samples to this surface, over the source bbox "
                                "diagonal (all samples, internal faces included)"),
        column("fidelity_reverse", f64, "mean distance from samples of this surface to the source surface, over the diagonal"),
        column("fidelity_visible", f64, "`fidelity` over source samples not hidden inside the solid"),
        column("hidden_fraction", f64, "share of the source area deeper than 0.5% of the diagonal inside the solid "
                                       "(internal faces and parts, dropped on purpose)"),
        column("distance_visible_p95", f64, "headline fidelity: 95th percentile distance from source-surface samples "
                                            "visible from outside (some ray from them escapes the source) to this "
                                            "surface, over the source bbox diagonal"),
        column("distance_reverse_p95", f64, "95th percentile distance from samples of this surface to the source "
                                            "surface, over the diagonal (what the conversion added)"),
        column("distance_hidden_p95", f64, "95th percentile distance from the source samples seen from no direction "
                                           "(inner surface, sealed parts) to this surface, over the diagonal; 0 when none"),
        column("hidden_area", f64, "share of the source area seen from no direction (96 rays per sample); out of "
                                   "the headline figure"),
        column("num_input_faces", i64, "faces of the source mesh as loaded"),
        column("num_components", i64, "pieces of the cleaned (welded) source mesh: faces joined through shared vertices"),
    ],
    notes="Object frame: metres, source axes, origin at the bbox centre of this mesh; "
          "object = source * scale + offset. Rows are deterministic (no timings).",
)
