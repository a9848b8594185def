"""Training throughput: steps per second of `clasp train`'s loop (priors.train.train) with the
training batches made in the training process (--data-workers 0, the baseline) against made ahead
by worker processes, in the same run, alternating the settings so that both see the same load.

Each setting trains --steps steps from the same start, --repeats times, with the shape cache of
priors.data emptied first (a worker starts with an empty one); the figure is the median of its
steps/s, start-up of the workers included. Validation and checkpoints are left to the last step.

    OMP_NUM_THREADS=1 python benchmarks/training.py [--dataset mugs] [--config plugins/configs/pssnet_cpu32.json]
        [--steps 300] [--workers 1,2] [--repeats 3] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
from timing import check_device, device_argument

from clasp_perception import registry
from clasp_perception.priors import data as training_data
from clasp_perception.priors.data import DataConfig
from clasp_perception.priors.train import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="mugs")
    parser.add_argument("--config", default=str(ROOT / "plugins" / "configs" / "pssnet_cpu32.json"))
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--workers", default="1,2", help="data-worker counts compared with 0")
    parser.add_argument("--repeats", type=int, default=3)
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)
    model = registry.load("shape_priors", "pssnet").config_class.from_dict(json.loads(Path(args.config).read_text()))
    data = DataConfig(dataset=args.dataset, resolution=model.resolution, voxel_size=model.voxel_size)
    settings = [0, *(int(w) for w in args.workers.split(","))]
    rates: dict[int, list[float]] = {w: [] for w in settings}
    for repeat in range(args.repeats):
        for workers in settings:
            config = TrainConfig(
                plugin="pssnet",
                data=data,
                model=model.to_dict(),
                steps=args.steps,
                batch_size=args.batch_size,
                lr=3e-4,
                val_every=args.steps,
                val_size=4,
                val_samples=2,
                checkpoint_every=args.steps,
                device=args.device,
                data_workers=workers,
            )
            training_data._DATASETS.clear()
            with tempfile.TemporaryDirectory() as out:
                start = time.perf_counter()
                train(config, Path(out) / "run")
                rates[workers].append(args.steps / (time.perf_counter() - start))
    print(
        f"pssnet {Path(args.config).name} on {args.dataset}, batch {args.batch_size}, {args.steps} steps, "
        f"{torch.get_num_threads()} torch threads, {args.device}; median of {args.repeats}"
    )
    base = statistics.median(rates[0])
    print(f"{'data workers':>12s} {'steps/s':>8s} {'vs 0':>6s}")
    for workers in settings:
        rate = statistics.median(rates[workers])
        print(f"{workers:12d} {rate:8.2f} {rate / base:6.2f}")


if __name__ == "__main__":
    main()
