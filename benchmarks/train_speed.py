"""Training speed of the refiner and ranker stages, and where each step's time goes, to size a run.

For each model (``small``, ``paper``) and stage (``refine``, ``rank``) it times, on a real dataset, the phases of
one training step done one after another in this process (no DataLoader workers, so nothing overlaps):

- ``data``: reading shards, selecting instances, depth filters, crops, augmentation, hypotheses (the loader's
  examples, without rendering);
- ``render``: the hypothesis renders of the batch (the loader workers' other job);
- ``forward``: the stage's loss, the networks' forward pass included (and, with ``stage.iterations`` > 1, the
  re-cut and re-render of each later step);
- ``backward``: backward pass and optimiser step.

``samples/s`` is the batch over the sum of the four; a real run overlaps ``data`` and ``render`` with the network
in its DataLoader workers (``data.loader.num_workers``), so its speed lies between that and the network's alone
(``net samples/s``, forward + backward). Rows print as they finish.

    python benchmarks/train_speed.py --dataset DATA [--models small paper] [--stages refine rank] [--steps 8]
    python benchmarks/train_speed.py --dataset DATA --device cuda --batch 64 stage.iterations=2
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import torch

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from hydra import compose, initialize_config_dir

from training.data import build_loader
from training.data.pipeline import hypothesis_renderer
from training.networks import build_networks
from training.stages import build_stage, stage_iterations
from training.trainer.optim import make_optimizer

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PHASES = ("data", "render", "forward", "backward")


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def measure(dataset: Path, model: str, stage: str, steps: int, batch: int | None, device: str,
            overrides: list[str]) -> dict[str, float]:
    """Seconds per step of each phase (mean over ``steps`` after one untimed warm-up step) and the batch size."""
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose("train", overrides=[f"stage={stage}", f"model={model}", f"data.root={dataset}",
                                          f"data.device={device}", "data.loader.num_workers=0",
                                          *([f"data.batch_size={batch}"] if batch else []), *overrides])
    renderer = hypothesis_renderer(cfg.data, cfg.data.root, device)
    renders_in_stage = stage == "e2e" or (stage == "refine" and stage_iterations(cfg) > 1)
    st = build_stage(cfg, renderer if renders_in_stage else None)
    data = st.data_config(cfg.data)
    loader = build_loader(data, device=device, num_workers=0)
    loader.stream.renderer = loader.renderer = None
    nets = {name: net.to(device).train() for name, net in build_networks(cfg, st.networks).items()}
    opt = make_optimizer([p for n in nets.values() for p in n.parameters()], cfg.trainer.optimizer)
    it = iter(loader)
    times = {p: [] for p in PHASES}
    for step in range(steps + 1):
        t0 = time.perf_counter()
        b = next(it)
        t1 = time.perf_counter()
        if st.render_in_loader:
            b = renderer(b)
        _sync(device)
        t2 = time.perf_counter()
        loss = st.loss(nets, b)["loss"]
        _sync(device)
        t3 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        _sync(device)
        t4 = time.perf_counter()
        if step:  # the first step loads meshes and compiles kernels
            for p, dt in zip(PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                times[p].append(dt)
    out = {p: float(np.mean(v)) for p, v in times.items()}
    out["batch"] = float(b["T_hyp"].shape[0])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, required=True, help="a generated dataset (shards/, models/)")
    p.add_argument("--models", nargs="+", default=["small", "paper"])
    p.add_argument("--stages", nargs="+", default=["refine", "rank"])
    p.add_argument("--steps", type=int, default=8, help="timed steps per row (after one warm-up step)")
    p.add_argument("--batch", type=int, default=None, help="data.batch_size (default: the config's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("overrides", nargs="*", help="training config overrides, e.g. stage.iterations=2")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    print(f"# {platform.node()}: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, device {a.device}; {a.dataset}; overrides {a.overrides or '-'}")
    print("| model | stage | batch | samples/s | net samples/s | data ms | render ms | forward ms | backward ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for model in a.models:
        for stage in a.stages:
            r = measure(a.dataset, model, stage, a.steps, a.batch, a.device, a.overrides)
            total = sum(r[p] for p in PHASES)
            net = r["forward"] + r["backward"]
            print(f"| {model} | {stage} | {int(r['batch'])} | {r['batch'] / total:.1f} | {r['batch'] / net:.1f} | "
                  + " | ".join(f"{1000 * r[p]:.0f}" for p in PHASES) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
