"""A PyTorch Dataset of rendered views straight from a deformgrasp output folder, with no deformgrasp import.

Each item is one view: the RGB image (3, H, W) float in [0, 1], depth (H, W) in metres (0 = no
surface), mask (H, W) bool, the camera (K (3, 3) in pixels, T (4, 4) object-to-camera, OpenCV axes)
and the object's grasps (G, 4, 4) gripper poses in the object frame. It reads the Parquet tables
with pyarrow and decodes the PNGs with PIL; the conventions are those of the dataset card.

    ds = ViewsDataset("dataset", split="train")
    loader = torch.utils.data.DataLoader(ds, batch_size=None, shuffle=True)
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pyarrow.dataset as pads
import torch
from PIL import Image

DEPTH_UNIT_M = 1e-4  # depth PNGs hold z-depth in 0.1 mm


def _png(value) -> np.ndarray:
    """An image column (the {bytes, path} struct pyarrow gives) as an array."""
    img = Image.open(io.BytesIO(value["bytes"]))
    return np.asarray(img, dtype=np.uint16) if img.mode.startswith("I") else np.asarray(img)


class ViewsDataset(torch.utils.data.Dataset):
    """Every rendered view of one split (train, validation or test) of a deformgrasp dataset."""

    def __init__(self, root: str | Path, split: str = "train"):
        root = Path(root)
        self.views = pads.dataset(sorted((root / "renders").glob(f"{split}-*.parquet"))).to_table().to_pylist()
        grasps = pads.dataset(sorted((root / "grasps").glob(f"{split}-*.parquet"))).to_table(
            columns=["object_id", "pose"]).to_pylist()
        self.grasps: dict[str, list] = {}
        for g in grasps:
            self.grasps.setdefault(g["object_id"], []).append(g["pose"])

    def __len__(self) -> int:
        return len(self.views)

    def __getitem__(self, i: int) -> dict:
        v = self.views[i]
        poses = self.grasps.get(v["object_id"], [])
        return {
            "object_id": v["object_id"],
            "image": torch.from_numpy(_png(v["rgb"]).astype(np.float32) / 255.0).permute(2, 0, 1),
            "depth": torch.from_numpy(_png(v["depth"]).astype(np.float32) * DEPTH_UNIT_M),
            "mask": torch.from_numpy(_png(v["mask"]).astype(bool)),
            "K": torch.tensor(v["intrinsics"], dtype=torch.float64),
            "T": torch.tensor(v["extrinsics"], dtype=torch.float64),
            "grasps": torch.tensor(np.asarray(poses, np.float64).reshape(-1, 4, 4)),
        }
