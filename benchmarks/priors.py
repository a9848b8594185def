"""Shape-prior throughput: encode + decode samples per second on CPU, fp32 and bf16 autocast.

For every installed prior and each of its shipped checkpoints (or, when it ships none, its "cpu"
and "original" configurations with untrained weights — the speed is the same), a batch of views
is encoded, one latent sampled per view and decoded; then decode + backward alone (the CLASP
projection's inner step).

    python benchmarks/priors.py [--batch 16] [--repeats 3] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import statistics

import torch
from timing import check_device, device_argument, run_times

from clasp_perception import registry


def timed(fn, repeats: int, device: str) -> float:
    """Median seconds of ``fn``."""
    return statistics.median(run_times(fn, repeats, device))


def models():
    for entry in registry.discover("shape_priors"):
        if not entry.ok:
            continue
        cls = entry.obj
        shipped = cls.checkpoints()
        if shipped:
            for name in shipped:
                yield f"{entry.name}:{name}", cls.load(name)
        else:
            for preset in ("cpu", "original"):
                yield f"{entry.name} ({preset}, untrained)", cls(getattr(cls.config_class, preset)())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    device_argument(parser)
    args = parser.parse_args()
    check_device(parser, args.device)
    device = torch.device(args.device)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {device}, batch {args.batch}")
    print(f"  {'model':34s} {'dtype':6s} {'encode+decode/s':>16s} {'decode+backward/s':>18s}")
    for label, prior in models():
        prior.to(device).eval()
        r = prior.resolution
        occ = (torch.rand(args.batch, r, r, r, device=device) > 0.95).float()
        free = (torch.rand(args.batch, r, r, r, device=device) > 0.5).float() * (1 - occ)
        for bf16 in (False, True):

            def encode_decode():
                with torch.no_grad(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                    prior.decode(prior.encode(occ, free).sample(1)[0])

            def decode_backward():
                latent = torch.zeros(args.batch, prior.latent_dim, device=device, requires_grad=True)
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                    prior.decode(latent).float().sum().backward()

            rate = args.batch / timed(encode_decode, args.repeats, args.device)
            grad_rate = args.batch / timed(decode_backward, args.repeats, args.device)
            print(f"  {label:34s} {'bf16' if bf16 else 'fp32':6s} {rate:16.1f} {grad_rate:18.1f}")


if __name__ == "__main__":
    main()
