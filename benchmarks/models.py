"""Training and inference throughput of the registered networks: samples/s.

A training step is forward + backward + Adam step on random crops in train mode; one sample is one
(rendered, observed) crop pair, so a ranker batch of B objects x K hypotheses is B * K samples.
Inference is a no-grad forward in eval mode on the same batch. Each configuration runs ``--warmup``
steps first, then times every step of at least ``--steps`` steps and ``--min-seconds``. The table
gives samples/s at the median step time and at the fastest step: on a machine shared with other
jobs the fastest step is the better estimate of what the hardware does.

    python benchmarks/models.py                                  # all variants, batch 16 (ranker 4 x K=4)
    python benchmarks/models.py --models refiner_small --batch 32 --device cuda
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from posenet.models import create_model, list_models


def _batch(model, batch: int, k: int, device: str):
    if model.role == "ranker":
        if batch % k:
            raise SystemExit(f"--batch {batch} must be a multiple of --k {k} for rankers")
        return model.example_inputs(batch // k, k=k), batch
    return model.example_inputs(batch), batch


def _loss(out):
    return sum(v.square().mean() for v in out.values()) if isinstance(out, dict) else out.square().mean()


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _rate(step, samples: int, warmup: int, steps: int, min_seconds: float, device: str) -> tuple[float, float]:
    """(median, best) samples/s over individually timed steps."""
    for _ in range(warmup):
        step()
    _sync(device)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < steps or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        step()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return samples / statistics.median(times), samples / min(times)


def measure(name: str, batch: int, k: int, device: str, warmup: int, steps: int, min_seconds: float) -> dict:
    """Training and inference samples/s of variant ``name``."""
    torch.manual_seed(0)
    model = create_model(name).to(device)
    inputs, samples = _batch(model, batch, k, device)
    inputs = [x.to(device) for x in inputs]
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def train_step():
        out = model(*inputs)
        opt.zero_grad(set_to_none=True)
        _loss(out).backward()
        opt.step()

    @torch.no_grad()
    def infer_step():
        model(*inputs)

    model.train()
    train = _rate(train_step, samples, warmup, steps, min_seconds, device)
    model.eval()
    infer = _rate(infer_step, samples, warmup, steps, min_seconds, device)
    return {"model": name, "params_m": sum(p.numel() for p in model.parameters()) / 1e6,
            "input": model.input_size, "batch": batch, "train": train, "infer": infer}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", nargs="+", default=list_models(), choices=list_models())
    ap.add_argument("--batch", type=int, default=16, help="crop pairs per step")
    ap.add_argument("--k", type=int, default=4, help="hypotheses per object for rankers")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--min-seconds", type=float, default=5.0)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"device {args.device}, torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"load average {load:.1f} at start")
    print("samples/s as median (best) over timed steps")
    print(f"{'model':<15} {'params':>8} {'input':>6} {'batch':>6} {'train/s':>16} {'infer/s':>16}")
    for name in args.models:
        r = measure(name, args.batch, args.k, args.device, args.warmup, args.steps, args.min_seconds)
        train, infer = (f"{m:.1f} ({b:.1f})" for m, b in (r["train"], r["infer"]))
        print(f"{r['model']:<15} {r['params_m']:>7.2f}M {r['input']:>6} {r['batch']:>6} {train:>16} {infer:>16}")


if __name__ == "__main__":
    main()
