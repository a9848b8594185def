"""Voxelized training shapes in one file, so that a prior trains where open3d is missing (a GPU
host) or without voxelizing again.

A mug or pitcher sample of priors.data pastes one block: a shape of its split voxelized at one
rotation. This file holds every (split, shape, rotation) block of a DataConfig, bit-packed, with
the settings that decide them, and `clasp train --shape-blocks FILE` reads them instead of
voxelizing (the same samples, so the same weights). The file is an .npz (numpy only): ``settings``
(JSON), and per block its split, shape and rotation ids, dims (N, 3), and bits, concatenated,
with offsets (N + 1,).

    python -m clasp_perception.priors.blocks --dataset mugs [--resolution 64] [--voxel-size M]
        [--seed 0] --out FILE.npz
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import time
from pathlib import Path

import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.io.atomic import atomic_file
from clasp_perception.priors.data import SPLITS, DataConfig, ShapeDataset

BLOCK_DATASETS = ("mugs", "pitchers")


def block_settings(config: DataConfig) -> dict:
    """What decides a config's blocks: the dataset, its seed, shapes per split, the voxel size
    (m) and the rotations (their count and a digest of the matrices)."""
    rotations = config.rotations()
    digest = hashlib.sha1(np.round(rotations, 9).tobytes()).hexdigest()[:16]
    return {
        "dataset": config.dataset,
        "seed": int(config.seed),
        "shapes": int(config.shapes),
        "voxel_size": float(config.voxel),
        "rotations": len(rotations),
        "rotation_digest": digest,
    }


class ShapeBlocks:
    """The blocks of one file (module docstring); ClaspError naming the file if it cannot be read."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            with np.load(self.path, allow_pickle=False) as f:
                self.settings = json.loads(str(f["settings"]))
                keys = np.stack([f["split"], f["shape"], f["rotation"]], axis=1)
                self._dims, self._offsets, self._bits = f["dims"], f["offsets"], f["bits"]
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
            raise ClaspError(f"not a shape-blocks file ({exc})", self.path) from None
        self._index = {tuple(int(v) for v in key): i for i, key in enumerate(keys)}

    def check(self, config: DataConfig) -> None:
        """ClaspError naming the file if its blocks were made with other settings than ``config``'s."""
        mine = block_settings(config)
        if differing := [k for k in mine if self.settings.get(k) != mine[k]]:
            what = ", ".join(f"{k} {self.settings.get(k)!r} (training: {mine[k]!r})" for k in differing)
            raise ClaspError(f"shape blocks made with other settings: {what}", self.path)

    def get(self, split_id: int, shape_id: int, rotation_id: int) -> tuple[np.ndarray, tuple[int, int, int]]:
        """(bits, dims) of one block, as ShapeDataset.packed_block gives them."""
        i = self._index.get((split_id, shape_id, rotation_id))
        if i is None:
            raise ClaspError(
                f"no block for split {SPLITS[split_id]} shape {shape_id} rotation {rotation_id}", self.path
            )
        return self._bits[self._offsets[i] : self._offsets[i + 1]], tuple(int(d) for d in self._dims[i])


@functools.lru_cache(maxsize=4)
def open_blocks(path: str) -> ShapeBlocks:
    """The ShapeBlocks of ``path``, read once per process (training checks it, then its train and
    validation sets read it)."""
    return ShapeBlocks(path)


def write_blocks(config: DataConfig, out: str | Path, progress=None) -> Path:
    """Voxelize every (split, shape, rotation) of ``config`` (mugs or pitchers) and write them to
    ``out`` atomically; progress: optional callable(done, total)."""
    if config.dataset not in BLOCK_DATASETS:
        raise ClaspError(f"shape blocks are made for {' and '.join(BLOCK_DATASETS)}, not {config.dataset!r}")
    rotations = len(config.rotations())
    ids, dims, bits = [], [], []
    total, done = len(SPLITS) * config.shapes * rotations, 0
    for split_id, split in enumerate(SPLITS):
        dataset = ShapeDataset(config, split)
        for shape_id in range(config.shapes):
            for rotation_id in range(rotations):
                packed, shape = dataset.packed_block(shape_id, rotation_id)
                ids.append((split_id, shape_id, rotation_id))
                dims.append(shape)
                bits.append(packed)
                done += 1
                if progress is not None:
                    progress(done, total)
    ids = np.asarray(ids, dtype=np.int32)
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in bits])]).astype(np.int64)
    with atomic_file(Path(out), "wb") as f:
        np.savez_compressed(
            f,
            settings=np.array(json.dumps(block_settings(config))),
            split=ids[:, 0],
            shape=ids[:, 1],
            rotation=ids[:, 2],
            dims=np.asarray(dims, dtype=np.int32),
            offsets=offsets,
            bits=np.concatenate(bits),
        )
    return Path(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, choices=BLOCK_DATASETS)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--voxel-size", type=float, default=None, help="m (default: 0.448 m / resolution)")
    parser.add_argument("--seed", type=int, default=0, help="the training seed (clasp train --seed)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    config = DataConfig(dataset=args.dataset, resolution=args.resolution, voxel_size=args.voxel_size, seed=args.seed)
    started = time.perf_counter()

    def progress(done: int, total: int) -> None:
        if done % 1000 == 0 or done == total:
            print(f"{done}/{total} blocks, {time.perf_counter() - started:.0f} s", flush=True)

    try:
        path = write_blocks(config, args.out, progress)
    except ClaspError as exc:
        raise SystemExit(f"error: {exc}") from None
    print(f"-> {path} ({path.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
