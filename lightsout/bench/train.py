"""``lightsout bench train``: training throughput (images/s) of a segmentation preset.

Runs ``--steps`` Adam steps of DeepLabV3+ (class-weighted cross-entropy, as ``train.main``) on
seeded random images of the preset's input size, after ``--warmup`` steps, and prints images/s per
precision (fp32, and mixed precision: bf16 autocast on CPU, fp16 AMP on CUDA), with what
``train``'s ``precision: auto`` runs as on this machine (``train_auto_runs_as``: fp32 on a CPU
without fast bf16, ``lightsout.segmentation.models.cpu_has_fast_bf16``).
Examples::

    lightsout bench train --preset cpu               # mobilenet_v2, 256x256, CPU
    lightsout bench train --preset paper --batch 8   # MiT-B5, 512x512 (GPU)
    lightsout bench train --preset cpu --size 128 --channels-last   # the channels_last layout
"""

from __future__ import annotations

import argparse
import json
import logging
import time

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--preset", default="cpu", help="training preset (lightsout.segmentation.train.confs)"
    )
    parser.add_argument("--batch", type=int, default=8, help="batch size")
    parser.add_argument("--size", type=int, default=0, help="input side (0 = the preset's)")
    parser.add_argument("--steps", type=int, default=10, help="timed steps")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument(
        "--channels", type=int, default=3, choices=(1, 3), help="3 = teacher, 1 = student"
    )
    parser.add_argument("--precision", default="both", choices=("fp32", "mixed", "both"))
    parser.add_argument(
        "--channels-last", action="store_true", help="model and batch in channels_last layout"
    )
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")


def measure(
    preset: str,
    batch: int,
    size: int,
    steps: int,
    warmup: int,
    channels: int,
    mixed: bool,
    device: str,
    channels_last: bool = False,
) -> dict:
    """Time ``steps`` training steps; returns a dict with images_per_s and the settings."""
    import torch
    import torch.nn.functional as F

    from ..segmentation import models, train

    conf = train.resolve_conf(preset, {"model": {"in_channels": channels}})
    side = size or conf["model"]["input_size"]
    dev = torch.device(
        ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
    )
    torch.manual_seed(0)
    layout = torch.channels_last if channels_last else torch.contiguous_format
    model = models.build_model(conf["model"]).to(dev, memory_format=layout).train()
    opt = torch.optim.Adam(model.parameters(), lr=conf["lr"])
    g = torch.Generator().manual_seed(0)
    x = torch.randint(0, 256, (batch, channels, side, side), dtype=torch.uint8, generator=g)
    x = x.to(dev).contiguous(memory_format=layout)
    y = torch.randint(0, 8, (batch, side, side), generator=g).to(dev)
    w = torch.ones(8, device=dev)
    scaler = torch.amp.GradScaler("cuda", enabled=mixed and dev.type == "cuda")
    dtype = torch.float16 if dev.type == "cuda" else torch.bfloat16

    def step():
        with torch.autocast(dev.type, dtype=dtype, enabled=mixed):
            logits = model(models.normalize(x))
        loss = F.cross_entropy(logits.float(), y, weight=w, ignore_index=255)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    for _ in range(warmup):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    name = (
        torch.cuda.get_device_name(dev)
        if dev.type == "cuda"
        else f"cpu ({torch.get_num_threads()} threads)"
    )
    return {
        "preset": preset,
        "encoder": conf["model"]["encoder"],
        "input": side,
        "batch": batch,
        "channels": channels,
        "layout": "channels_last" if channels_last else "contiguous",
        "precision": ("fp16-amp" if dev.type == "cuda" else "bf16-autocast") if mixed else "fp32",
        "train_auto_runs_as": models.precision_name(dev, "auto"),  # what `precision: auto` picks
        "device": name,
        "steps": steps,
        "seconds": round(dt, 3),
        "images_per_s": round(batch * steps / dt, 2),
    }


def run(args: argparse.Namespace) -> int:
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    modes = {"fp32": [False], "mixed": [True], "both": [False, True]}[args.precision]
    for mixed in modes:
        r = measure(
            args.preset,
            args.batch,
            args.size,
            args.steps,
            args.warmup,
            args.channels,
            mixed,
            args.device,
            args.channels_last,
        )
        print(json.dumps(r))  # a benchmark's figures are its output
    return 0
