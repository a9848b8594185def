"""CLASP update speed: a contact update's latent projection (paper §4.2), default vs sequential reference.

The rows are those CLASP's update projects for the first contact of a simulated log (scene
``shallow_box``, seed 0, simulated into a temporary folder unless --log is given): the log is
perceived, the scene takes the robot measurements up to and including the first contact (swept
free space and that contact's CHS; the belief is not updated for the earlier ones), each of the P
particles samples its latents from the prior given the view (as Method.initialise does), and every
particle/candidate-object pair becomes a row with the new contact assigned, its known-free mask
the object's swept free space (as Clasp._update and Clasp._project build them).

On exactly these inputs it times, per prior:

- ``default``: clasp.projection.project as the CLASP stage runs it (fp32, all rows in one batch,
  rows leave it when done, the decoder evaluated only at the constraint voxels, gradients only
  where they are non-zero); with --bf16 also under bfloat16 autocast;
- ``sequential``: project_sequential, one row at a time with torch.optim.Adam, decoding the whole
  grid through the ConvTranspose3d decoder (the original's way), fp32, on the first K rows only
  (--reference-particles).

Priors: ``original``: PSSNet with the paper's configuration (64³, 64–512 channels, about 25 M
parameters) with seeded random weights: untrained, so its outcomes mean nothing, only its speed
does; ``pssnet_aab``: the shipped trained CPU-size PSSNet (8–64 channels, same grid).

Rows of the table, each after a one-step warm-up on two rows (medians over --repeats): the
sequential reference on the first K rows, the default on the same K rows, the default on all
rows (and bf16 with --bf16). Reported: wall time, particle-steps (gradient steps summed over
rows), particle-steps/s, peak memory (CPU: the rise of the process's resident set over its size
on entry, sampled every 5 ms; CUDA: the rise of torch.cuda.max_memory_allocated) and how the
rows ended; then on how many of the K common rows the default's verdict (satisfied or not) and
step count equal the reference's, the speed-up of the default over the reference in
particle-steps/s, in wall time on the K common rows, and the whole update's wall time against
the reference's time scaled to all rows, and bf16's agreement with fp32.

Cost on CPU (2 cores): with pssnet_aab the default update of 100 particles takes about 2 s; the
sequential reference costs about 8 ms per particle-step. At paper size the reference costs about
0.6 s per particle-step, so keep K small there (e.g. --prior original --particles 16
--max-steps 5 --reference-particles 2 for a look in minutes).

    python benchmarks/clasp_update.py [--prior original|pssnet_aab] [--particles 100] [--max-steps 100]
        [--reference-particles K (default 16 on cpu, all on cuda)] [--bf16] [--device cpu|cuda]
        [--log DIR] [--repeats 1] [--profile N]

Goals (issue 15): with pssnet_aab on CPU the default ≥ 10× the sequential reference in
particle-steps/s, and a 100-particle contact update ≤ 5 s; on a GPU one update of 100 particles
at paper size ≤ 0.5 s.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import gc
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import psutil
import torch

from clasp_perception import registry
from clasp_perception.clasp.projection import (
    Constraints,
    Outcome,
    ProjectionConfig,
    ProjectionResult,
    project,
    project_sequential,
)
from clasp_perception.clasp.scene import Scene
from clasp_perception.io import open_log
from clasp_perception.perception.pipeline import Perception
from clasp_perception.perception.segmentation import default_segmenter_name
from clasp_perception.plugins.pssnet import PSSNet, PSSNetConfig
from clasp_perception.priors.interface import LatentDistribution, load_prior
from clasp_perception.robot.sweep import load_log_robot

PRIORS = ("original", "pssnet_aab")
LIBC = ctypes.CDLL(ctypes.util.find_library("c")) if ctypes.util.find_library("c") else None


@dataclass
class Rows:
    """One projection problem: latents, mean, log_var (B, D) and the rows' constraints."""

    latents: torch.Tensor
    mean: torch.Tensor
    log_var: torch.Tensor
    constraints: Constraints
    description: str

    def first(self, k: int) -> Rows:
        index = torch.arange(k, device=self.latents.device)
        return Rows(self.latents[:k], self.mean[:k], self.log_var[:k], self.constraints.rows(index), self.description)


def perceive(log: Path):
    """The log's perceived objects (default segmenter), robot model and measurements."""
    reader = open_log(log)
    perception = Perception(registry.load("segmenters", default_segmenter_name(reader))())
    for frame in reader.frames():
        perception.add_frame(frame)
    model, measurements = load_log_robot(reader)
    return perception.observations(), model, measurements


def contact_rows(observations, model, measurements, prior, particles: int, seed: int, device) -> Rows:
    """CLASP's rows for the first contact: every particle × every object that can explain it."""
    scene = Scene(observations, prior, None, model)
    for m in measurements:
        scene.add_measurement(m)
        if m.contact is not None:
            break
    if not scene.contacts or not scene.contacts[-1].candidates:
        raise SystemExit("the log has no contact that an object can explain: nothing to project")
    candidates = scene.contacts[-1].candidates
    occupied = torch.stack([o.view_occupied for o in scene.objects]).float().to(device)
    free_view = torch.stack([o.view_free for o in scene.objects]).float().to(device)
    with torch.no_grad():
        encoded = prior.encode(occupied, free_view)
    distribution = LatentDistribution(encoded.mean.float(), encoded.log_var.float())
    latents = distribution.sample(particles, torch.Generator().manual_seed(seed))  # (P, J, D)
    pairs = torch.cartesian_prod(torch.arange(particles), torch.tensor(candidates))
    p, j = pairs[:, 0].to(device), pairs[:, 1].to(device)
    J = len(scene.objects)
    free = torch.stack([o.swept_free.reshape(-1) for o in scene.objects]).to(device)
    chs = [o.hypotheses(0).reshape(-1).nonzero()[:, 0].to(device) for o in scene.objects]
    row_chs = torch.zeros((len(pairs), J), dtype=torch.bool, device=device)
    row_chs[torch.arange(len(pairs), device=device), j] = True
    description = (
        f"first contact at measurement {scene.contacts[-1].measurement} of {len(measurements)}; {J} objects, "
        f"{len(candidates)} candidates; CHS sizes {[len(c) for c in chs]} voxels; swept free "
        f"{[int(o.swept_free.sum()) for o in scene.objects]} voxels"
    )
    return Rows(
        latents[p, j],
        distribution.mean[j],
        distribution.log_var[j],
        Constraints(free, j, chs, row_chs),
        description,
    )


class PeakMemory:
    """Peak memory of the enclosed code in bytes: on CUDA torch's peak allocation, on CPU the rise
    of the resident set over its size on entry (sampled every ``interval`` s by a thread)."""

    def __init__(self, device: torch.device, interval: float = 0.005):
        self.device, self.interval = device, interval
        self.peak = 0

    def __enter__(self) -> PeakMemory:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self.base = torch.cuda.memory_allocated(self.device)
            return self
        gc.collect()
        if LIBC is not None:
            LIBC.malloc_trim(0)  # hand freed heap back, so that the rise is this run's own
        self.process = psutil.Process()
        self.base = self.highest = self.process.memory_info().rss
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._sample, daemon=True)
        self.thread.start()
        return self

    def _sample(self) -> None:
        while not self.stop.wait(self.interval):
            self.highest = max(self.highest, self.process.memory_info().rss)

    def __exit__(self, *exc) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            self.peak = torch.cuda.max_memory_allocated(self.device) - self.base
            return
        self.stop.set()
        self.thread.join()
        self.highest = max(self.highest, self.process.memory_info().rss)
        self.peak = self.highest - self.base


@dataclass
class Timing:
    """Median wall time (s) and largest peak memory (bytes) over repeats; the last result."""

    seconds: float
    peak: int
    result: ProjectionResult

    @property
    def steps(self) -> int:
        return int(self.result.steps.sum())

    @property
    def rate(self) -> float:
        return self.steps / self.seconds


def timed(fn, rows: Rows, prior, config: ProjectionConfig, repeats: int, device: torch.device) -> Timing:
    """``fn`` (project or project_sequential) on ``rows``, after a one-step warm-up on two rows."""
    warm = rows.first(min(2, len(rows.latents)))
    fn(prior, warm.latents, warm.mean, warm.log_var, warm.constraints, replace(config, max_steps=1))
    times, peaks = [], []
    for _ in range(repeats):
        with PeakMemory(device) as memory:
            start = time.perf_counter()
            result = fn(prior, rows.latents, rows.mean, rows.log_var, rows.constraints, config)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            times.append(time.perf_counter() - start)
        peaks.append(memory.peak)
    return Timing(statistics.median(times), max(peaks), result)


def make_prior(name: str, seed: int, device: torch.device):
    if name == "original":
        torch.manual_seed(seed)
        return PSSNet(PSSNetConfig.original()).to(device).eval().requires_grad_(False), "untrained, seeded"
    return load_prior("pssnet", name, device).eval().requires_grad_(False), "trained"


def outcomes(result: ProjectionResult) -> str:
    """How many rows ended how, e.g. "satisfied 3, step_limit 1"."""
    counts = {o.name.lower(): int((result.outcome == o).sum()) for o in Outcome}
    return ", ".join(f"{name} {n}" for name, n in counts.items() if n)


def benchmark(name, observations, model, measurements, args, device) -> None:
    prior, kind = make_prior(name, args.seed, device)
    parameters = sum(t.numel() for t in prior.parameters())
    rows = contact_rows(observations, model, measurements, prior, args.particles, args.seed, device)
    B = len(rows.latents)
    K = min(args.reference_particles or (B if device.type == "cuda" else 16), B)
    config = ProjectionConfig(max_steps=args.max_steps, prior_term="paper")  # as timed before the hinge default
    runs = {  # smallest first: the CPU peak is the rise of the resident set
        f"sequential fp32, first {K} rows": timed(
            project_sequential, rows.first(K), prior, config, args.repeats, device
        ),
        f"default fp32, first {K} rows": timed(project, rows.first(K), prior, config, args.repeats, device),
        f"default fp32, all {B} rows": timed(project, rows, prior, config, args.repeats, device),
    }
    if args.bf16:
        runs[f"default bf16, all {B} rows"] = timed(
            project, rows, prior, replace(config, bf16=True), args.repeats, device
        )
    reference, default_k, default, *bf16 = runs.values()

    print(
        f"\nprior {name} ({kind}, {parameters / 1e6:.1f} M parameters, {prior.resolution}^3): {B} rows "
        f"= {args.particles} particles x candidate objects, at most {args.max_steps} steps"
    )
    print(f"  {rows.description}")
    print(f"  {'':34s} {'wall s':>9s} {'particle-steps':>15s} {'steps/s':>9s} {'peak MiB':>9s}  outcomes")
    for label, run in runs.items():
        print(
            f"  {label:34s} {run.seconds:9.2f} {run.steps:15d} {run.rate:9.2f} {run.peak / 2**20:9.0f}  "
            f"{outcomes(run.result)}"
        )

    verdicts = int((default.result.satisfied[:K].cpu() == reference.result.satisfied.cpu()).sum())
    steps = int((default.result.steps[:K].cpu() == reference.result.steps.cpu()).sum())
    print(
        f"  agreement on the first {K} of {B} rows (the reference's): the same verdict on {verdicts} of {K} "
        f"({int(default.result.satisfied[:K].sum())} vs {int(reference.result.satisfied.sum())} satisfied), "
        f"the same number of steps on {steps} of {K}"
    )
    speedup = default.rate / reference.rate
    estimate = reference.seconds * B / K
    print(
        f"  speed-up default / sequential: {speedup:.1f}x in particle-steps/s (all {B} rows vs the {K}); "
        f"{reference.seconds / default_k.seconds:.1f}x in wall time on the {K} common rows; whole update "
        f"{default.seconds:.2f} s vs {estimate:.1f} s estimated sequentially ({K}-row time x {B}/{K})"
    )
    if bf16:
        agree = int((bf16[0].result.satisfied == default.result.satisfied).sum())
        print(
            f"  default bf16 / fp32: {bf16[0].rate / default.rate:.2f}x in particle-steps/s; the same verdict on "
            f"{agree} of {B} rows"
        )
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            project(prior, rows.latents, rows.mean, rows.log_var, rows.constraints, config)
        print(f"  where the default's time goes (torch profiler, all {B} rows, self time):")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.profile))
    as_issue = "" if (args.particles, args.max_steps) == (100, 100) else " (set for 100 particles, 100 steps)"
    if device.type == "cuda":
        label, fastest = min(list(runs.items())[2:], key=lambda item: item[1].seconds)
        met = "met" if fastest.seconds <= 0.5 else "not met"
        print(f"  goal <= 0.5 s per update on a GPU{as_issue}: {met} ({label}, {fastest.seconds:.3f} s)")
    else:
        print(f"  goal >= 10x the sequential reference on CPU{as_issue}: {'met' if speedup >= 10 else 'not met'}")
        whole = "met" if default.seconds <= 5 else "not met"
        print(f"  goal a 100-particle contact update <= 5 s on CPU{as_issue}: {whole} ({default.seconds:.2f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prior", choices=PRIORS, action="append", help="default: both, one after the other")
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument(
        "--reference-particles", type=int, help="rows the sequential reference runs (default: 16 on cpu, all on cuda)"
    )
    parser.add_argument("--bf16", action="store_true", help="also time the default update under bf16 autocast")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--log", type=Path, help="a recorded log (default: simulate shallow_box, seed 0)")
    parser.add_argument("--seed", type=int, default=0, help="particles and the untrained weights")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument(
        "--profile", type=int, default=0, metavar="N", help="also print the N costliest ops of the default"
    )
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available here")
    device = torch.device(args.device)

    with tempfile.TemporaryDirectory() as tmp:
        log = args.log
        if log is None:
            from clasp_perception.simulation.simulator import SimulationConfig, simulate

            log = Path(tmp) / "shallow_box_0"
            simulate("shallow_box", log, SimulationConfig(seed=0))
        observations, model, measurements = perceive(log)
        print(
            f"CLASP contact update on {log.name}: torch {torch.__version__}, {torch.get_num_threads()} threads, "
            f"device {device}; {args.repeats} repeat(s), medians"
        )
        for name in args.prior or PRIORS:
            benchmark(name, observations, model, measurements, args, device)


if __name__ == "__main__":
    main()
