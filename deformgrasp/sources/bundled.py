"""The objects shipped inside pybullet's `pybullet_data`, so the main job needs no download.

The 1000 procedural `random_urdfs/NNN/NNN.obj` objects (category `random`) and the named
objects (mug, duck, teddy, bunny, …). The mesh scale their URDF declares is recorded as
`source_scale`; the metric size itself is set later by the watertight stage's size rules.
"""
from __future__ import annotations

import re
from pathlib import Path

# category -> (mesh, urdf that declares its scale or None)
NAMED = {
    "mug": ("objects/mug.obj", "objects/mug.urdf"),
    "duck": ("duck.obj", "duck_vhacd.urdf"),
    "teddy": ("teddy2_VHACD_CHs.obj", "teddy_vhacd.urdf"),
    "bunny": ("bunny.obj", None),
    "soccerball": ("soccerball.obj", "soccerball.urdf"),
    "torus": ("torus/torus_textured.obj", None),
    "lego": ("lego/lego.obj", "lego/lego.urdf"),
    "jenga": ("jenga/jenga.obj", None),
    "concave_box": ("toys/concave_box.obj", None),
    "cube": ("toys/cube.obj", None),
    "cylinder": ("toys/cylinder.obj", None),
    "prism": ("toys/prism.obj", None),
    "shape_sorter": ("toys/shape_sorter.obj", None),
}

_SCALE = re.compile(r'<mesh\s+filename="([^"]+)"\s+scale="([^"]+)"')


def data_root() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()).resolve()


def _urdf_scale(urdf: Path, mesh_name: str) -> float:
    if not urdf.is_file():
        return 1.0
    for name, scale in _SCALE.findall(urdf.read_text(errors="replace")):
        if Path(name).name == mesh_name:
            vals = [float(v) for v in scale.split()]
            # Non-uniform URDF scales (jenga) are not a shape's own size; keep uniform ones only.
            return vals[0] if len(set(vals)) == 1 else 1.0
    return 1.0


def candidates(root: Path) -> list[dict]:
    out = []
    for obj in sorted((root / "random_urdfs").glob("*/*.obj")):
        rel = obj.relative_to(root).as_posix()
        out.append(dict(object_id=f"bundled-random-{obj.stem}", category="random", synset="", source="bundled",
                        source_path=rel, source_scale=_urdf_scale(obj.with_suffix(".urdf"), obj.name)))
    for cat, (mesh, urdf) in NAMED.items():
        if (root / mesh).is_file():
            out.append(dict(object_id=f"bundled-{cat}", category=cat, synset="", source="bundled", source_path=mesh,
                            source_scale=_urdf_scale(root / urdf, Path(mesh).name) if urdf else 1.0))
    return out
