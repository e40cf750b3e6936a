"""``hybridgrasp bench model``: images per second of the hybrid actor (or GGCNN) at 128 x 128, inference and
training."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace

from hybridgrasp.config import Validated, require_choice, require_int

VARIANTS = ("baseline", "relu_first", "channels_last", "compile")
NETWORKS = ("hpg", "ggcnn")


@dataclass(frozen=True)
class BenchModelConfig(Validated):
    """Time the H-PG network (or GGCNN): inference (greedy planning) and a training step, median of runs."""

    image_size: int = 128
    """Square input size (the paper's 128)."""
    batch: int = 16
    """Images per call (the training batch of `train hpg`)."""
    repeats: int = 5
    """Timed runs per setting; the median is reported."""
    threads: int = 0
    """torch intra-op threads (0: torch's default, one per core)."""
    variants: tuple[str, ...] = ("baseline", "relu_first", "channels_last", "compile")
    """Settings to measure: baseline (eager, NCHW, ReLU before each max-pool as the paper lists them),
    relu_first (the same in channels-last), channels_last (what the project uses: channels-last, each
    max-pool before its ReLU), compile (torch.compile of that model)."""
    network: str = "hpg"
    """Network to time: hpg (the hybrid actor, a REINFORCE step) or ggcnn (GGCNN, a step of its supervised
    loss; relu_first does not apply to it)."""
    upsample: str = "transposed"
    """Encoder upsampling to time: transposed (the paper's) or resize (see `train hpg --upsample`)."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        from hybridgrasp.policies.hpg import UPSAMPLING

        require_choice("upsample", self.upsample, UPSAMPLING)
        require_choice("network", self.network, NETWORKS)
        if self.network == "ggcnn" and "relu_first" in self.variants:
            raise ValueError("variants: relu_first is the hybrid actor's; GGCNN's layers keep the ReLU first")
        require_int("image_size", self.image_size, 16, 1024)
        require_int("batch", self.batch, 1)
        require_int("repeats", self.repeats, 1)
        require_int("threads", self.threads, 0, 256)
        unknown = set(self.variants) - set(VARIANTS)
        if unknown:
            raise ValueError(f"variants must be among {', '.join(VARIANTS)}; got {sorted(unknown)}")


def _time(fn, repeats: int) -> list[float]:
    fn()  # warm-up (and compilation)
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def _hpg(cfg: BenchModelConfig, variant: str):
    """The hybrid actor in `variant`'s settings, and a REINFORCE step on it."""
    import torch

    from hybridgrasp.policies.hpg import HybridActor, hybrid_log_prob

    model = HybridActor(upsample=cfg.upsample)  # channels-last, as the planner and training use it
    if variant == "baseline":  # contiguous (NCHW) layout, what channels_last is measured against
        model.memory_format = torch.contiguous_format
        model = model.to(memory_format=torch.contiguous_format)
    if variant in ("baseline", "relu_first"):  # the paper's order: ReLU on the full map, then the pool
        for block in model.encoder.down:
            block[1], block[2] = block[2], block[1]
    pixel = torch.randint(cfg.image_size ** 2, (cfg.batch,))
    angle = torch.zeros(cfg.batch)

    def loss(net, x):
        log_p, log_phi = hybrid_log_prob(*net(x), pixel, angle, 0.1)
        return -(log_p + log_phi).mean()

    return model, loss


def _ggcnn(cfg: BenchModelConfig, variant: str):
    """GGCNN in `variant`'s layout, and a step of its supervised loss on random footprint targets."""
    import torch

    from hybridgrasp.policies.ggcnn import GGCNN
    from hybridgrasp.train.ggcnn import losses

    model = GGCNN()
    model.memory_format = torch.contiguous_format if variant == "baseline" else torch.channels_last
    model = model.to(memory_format=model.memory_format)
    targets = torch.zeros(cfg.batch, 4, cfg.image_size, cfg.image_size)
    targets[:, 0, :8, :8] = 1.0

    def loss(net, x):
        return losses(net, x, targets, 50.0)["total"]

    return model, loss


def bench_model(cfg: BenchModelConfig) -> dict:
    import torch

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(0)
    make = _hpg if cfg.network == "hpg" else _ggcnn
    results = {}
    for variant in cfg.variants:
        model, loss = make(cfg, variant)
        x = torch.randn(cfg.batch, 1, cfg.image_size, cfg.image_size)
        net = torch.compile(model) if variant == "compile" else model
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)

        def infer(net=net, x=x):
            with torch.inference_mode():
                net.eval()
                net(x)

        def train(net=net, x=x, optimizer=optimizer, loss=loss):
            net.train()
            value = loss(net, x)
            optimizer.zero_grad(set_to_none=True)
            value.backward()
            optimizer.step()

        inf, tr = _time(infer, cfg.repeats), _time(train, cfg.repeats)
        results[variant] = {"inference_images_per_second": cfg.batch / statistics.median(inf),
                            "train_images_per_second": cfg.batch / statistics.median(tr),
                            "inference_runs_s": inf, "train_runs_s": tr}
    flops = {**_flops(cfg, make), "matmul_gflops": _matmul_gflops(cfg.repeats)}
    for v in results.values():  # how much of the CPU's arithmetic each setting uses
        v["inference_gflops"] = v["inference_images_per_second"] * flops["inference_gflop_per_image"]
        v["train_gflops"] = v["train_images_per_second"] * flops["train_gflop_per_image"]
    return {"benchmark": "model", "network": cfg.network, "image_size": cfg.image_size, "batch": cfg.batch,
            "repeats": cfg.repeats, "threads": torch.get_num_threads(), "upsample": cfg.upsample,
            "parameters": sum(p.numel() for p in make(cfg, "channels_last")[0].parameters()), **flops,
            "variants": results}


def _matmul_gflops(repeats: int, n: int = 2048) -> float:
    """What this CPU's BLAS does on one large n x n float32 matrix product (2 n^3 FLOP), median of runs: the
    reference the network's GFLOP/s can be held against."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    return 2 * n ** 3 / statistics.median(_time(lambda: torch.mm(a, b), repeats)) / 1e9


def _flops(cfg: BenchModelConfig, make) -> dict:
    """Floating-point operations per image of one inference and one training step (forward and backward),
    counted by torch's FLOP counter (convolutions and matrix products, 2 per multiply-add)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    model, loss = make(replace(cfg, batch=1), "channels_last")
    x = torch.randn(1, 1, cfg.image_size, cfg.image_size)
    with FlopCounterMode(display=False) as train:
        loss(model, x).backward()
    with FlopCounterMode(display=False) as infer, torch.inference_mode():
        model(x)
    return {"inference_gflop_per_image": infer.get_total_flops() / 1e9,
            "train_gflop_per_image": train.get_total_flops() / 1e9}


def run(cfg: BenchModelConfig) -> tuple[dict, str]:
    r = bench_model(cfg)
    name = f"hybrid actor ({r['upsample']} upsampling)" if r["network"] == "hpg" else "GGCNN"
    lines = [f"bench model: {name}, {r['parameters'] / 1e6:.2f} M parameters, "
             f"{r['image_size']}^2 input, "
             f"batch {r['batch']}, {r['threads']} threads, median of {r['repeats']}"]
    lines.append(f"  {r['inference_gflop_per_image']:.2f} GFLOP per image inferred, "
                 f"{r['train_gflop_per_image']:.2f} per image trained (forward and backward); "
                 f"a {2048}^2 matrix product runs at {r['matmul_gflops']:.1f} GFLOP/s")
    for name, v in r["variants"].items():
        lines.append(f"  {name:<14} inference {v['inference_images_per_second']:6.1f} img/s "
                     f"({v['inference_gflops']:5.1f} GFLOP/s)   training {v['train_images_per_second']:6.1f} img/s "
                     f"({v['train_gflops']:5.1f} GFLOP/s)")
    return r, "\n".join(lines)
