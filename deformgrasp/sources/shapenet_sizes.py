"""Real-world sizes of the 55 ShapeNetCore categories: the longest bbox side a robot would meet, in metres.

ShapeNetCore v1/v2 models are normalised to a unit diagonal (v2: a unit-diagonal box around the
model), so their own size says nothing; ShapeNetSem, which ACRONYM sizes from, carries real
units but covers other models. This table gives each synset one real-world longest side, so a
ShapeNetCore chair is a chair (0.9 m) and not the 5 cm toy Dex-Net's 4 cm minimum side made it.

How each value was chosen (the `why` of each row): household objects take a typical real size
(a standard product dimension where there is one: a soda can is 0.122 m, a bathtub 1.5-1.7 m);
categories that exist in the world only at a size no robot handles (airplanes, buses, ships,
towers, trains, rockets, motorcycles, cars) take the size of the model or toy of them a robot
meets on a table, and say so. ShapeNet's models within a category vary (a floor lamp and a desk
lamp are both "lamp"); one value per synset keeps the category's proportions between models as
ShapeNet drew them, and a recipe overrides any row (`watertight.synset_sizes`).

The watertight stage applies it (docs/sizes.md): a category in `size_rules` first, then this
table by synset, then, for anything else (the bundled objects, `dir:` sources), Dex-Net's rule
(smallest side 4 cm, longest at most `max_longest_side`).
"""
from __future__ import annotations

# synset: (category, longest side in metres, why)
SHAPENET_SIZES: dict[str, tuple[str, float, str]] = {
    "02691156": ("airplane", 0.30, "toy or desk model; real airliners are 30-70 m"),
    "02747177": ("ashcan", 0.60, "kitchen or office bin, 0.5-0.7 m tall"),
    "02773838": ("bag", 0.40, "handbag or backpack, 0.3-0.5 m"),
    "02801938": ("basket", 0.40, "household basket, 0.3-0.5 m"),
    "02808440": ("bathtub", 1.60, "standard bathtub, 1.5-1.7 m long"),
    "02818832": ("bed", 2.00, "a mattress is about 2 m long"),
    "02828884": ("bench", 1.50, "park or garden bench, 1.2-1.8 m"),
    "02843684": ("birdhouse", 0.30, "0.2-0.4 m"),
    "02871439": ("bookshelf", 1.80, "floor-standing shelf, 1.8 m tall"),
    "02876657": ("bottle", 0.30, "wine bottle 0.30 m; a 0.5 l water bottle 0.21 m"),
    "02880940": ("bowl", 0.16, "cereal or soup bowl, 0.14-0.18 m across"),
    "02924116": ("bus", 0.25, "toy bus; real buses are 12 m"),
    "02933112": ("cabinet", 1.00, "cupboard or sideboard, about 1 m"),
    "02942699": ("camera", 0.13, "compact or DSLR body, 0.1-0.15 m"),
    "02946921": ("can", 0.12, "a 330 ml soda can is 0.122 m tall"),
    "02954340": ("cap", 0.28, "baseball cap, brim to back"),
    "02958343": ("car", 0.20, "toy car; real cars are 4-5 m"),
    "02992529": ("cellular_telephone", 0.15, "a smartphone is 0.14-0.16 m"),
    "03001627": ("chair", 0.90, "dining or office chair, 0.8-1.0 m tall"),
    "03046257": ("clock", 0.30, "wall or mantel clock, 0.2-0.4 m"),
    "03085013": ("computer_keyboard", 0.45, "full-size keyboard is 0.44-0.46 m wide"),
    "03207941": ("dishwasher", 0.85, "standard under-counter unit, 0.85 m tall"),
    "03211117": ("display", 0.55, "a 24 inch monitor is 0.53-0.55 m wide"),
    "03261776": ("earphone", 0.18, "over-ear headphones, 0.16-0.2 m"),
    "03325088": ("faucet", 0.30, "kitchen tap, 0.2-0.4 m"),
    "03337140": ("file", 1.30, "four-drawer filing cabinet, 1.3 m tall"),
    "03467517": ("guitar", 1.00, "acoustic or electric guitar, 0.95-1.05 m"),
    "03513137": ("helmet", 0.30, "bicycle or motorcycle helmet, 0.25-0.32 m"),
    "03593526": ("jar", 0.30, "vase or jar, 0.2-0.4 m"),
    "03624134": ("knife", 0.25, "kitchen knife, 0.2-0.33 m (the recipe's knife rule)"),
    "03636649": ("lamp", 0.60, "desk or table lamp, 0.4-0.7 m; floor lamps (1.6 m) are rarer in ShapeNet"),
    "03642806": ("laptop", 0.35, "a 14-15 inch laptop is 0.32-0.36 m wide"),
    "03691459": ("loudspeaker", 0.40, "bookshelf or floor speaker, 0.25-1 m"),
    "03710193": ("mailbox", 1.20, "most ShapeNet mailboxes stand on a post, 1.1-1.3 m"),
    "03759954": ("microphone", 0.20, "handheld microphone, 0.18-0.2 m (stands taller)"),
    "03761084": ("microwave", 0.50, "countertop microwave, 0.45-0.55 m wide"),
    "03790512": ("motorcycle", 0.20, "toy motorcycle; real ones are about 2 m"),
    "03797390": ("mug", 0.12, "coffee mug with handle (the recipe's mug rule)"),
    "03928116": ("piano", 1.50, "upright piano, 1.4-1.55 m wide"),
    "03938244": ("pillow", 0.60, "standard pillow, 0.5-0.75 m"),
    "03948459": ("pistol", 0.20, "handgun, 0.15-0.22 m"),
    "03991062": ("pot", 0.30, "flowerpot with its plant, 0.2-0.4 m"),
    "04004475": ("printer", 0.45, "desktop printer, 0.4-0.5 m"),
    "04074963": ("remote_control", 0.20, "TV remote, 0.15-0.22 m (the recipe's remote rule)"),
    "04090263": ("rifle", 1.00, "rifle, 0.9-1.1 m"),
    "04099429": ("rocket", 0.40, "model rocket; real ones are 30-110 m"),
    "04225987": ("skateboard", 0.80, "standard deck, 0.78-0.82 m"),
    "04256520": ("sofa", 2.00, "three-seat sofa, 1.8-2.2 m"),
    "04330267": ("stove", 0.75, "kitchen range, 0.6-0.9 m"),
    "04379243": ("table", 1.50, "dining table 1.2-1.8 m; side tables are smaller"),
    "04401088": ("telephone", 0.15, "ShapeNet's telephones are mostly smartphones, 0.14-0.16 m"),
    "04460130": ("tower", 0.40, "model or ornament tower; real towers are tens to hundreds of metres"),
    "04468005": ("train", 0.30, "toy or model train car; real ones are 20-25 m"),
    "04530566": ("vessel", 0.40, "model boat or ship; real vessels are metres to hundreds of metres"),
    "04554684": ("washer", 0.85, "front-loading washing machine, 0.85 m tall"),
}


def synset_sizes() -> dict[str, float]:
    """synset id -> longest side in metres, the watertight stage's default `synset_sizes`."""
    return {s: m for s, (_, m, _) in SHAPENET_SIZES.items()}
