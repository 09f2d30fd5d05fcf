"""Training throughput by precision and memory layout: bf16 autocast or fp32, contiguous or
channels_last, for the pipeline's cpu preset (MobileNetV2 DeepLabV3+) at 128 px, batch 8.

    python tools/train_layout_bench.py [--channels 3|1]

10 timed Adam steps after 4 untimed ones on seeded random images; prints images/s per setting.
"""

import argparse
import time

import torch
import torch.nn.functional as F

from lightsout.segmentation import models, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channels", type=int, default=3, choices=(1, 3))
    a = ap.parse_args()
    mc = dict(train.resolve_conf("cpu", {"model": {"input_size": 128}})["model"])
    mc["in_channels"] = a.channels
    for prec in ("bf16", "fp32"):
        for cl in (False, True):
            torch.manual_seed(0)
            m = models.build_model(mc, quiet=True)
            fmt = torch.channels_last if cl else torch.contiguous_format
            m = m.to(memory_format=fmt)
            opt = torch.optim.Adam(m.parameters(), 3e-3)
            x = torch.rand(8, a.channels, 128, 128).contiguous(memory_format=fmt)
            y = torch.randint(0, 8, (8, 128, 128))
            for i in range(14):
                if i == 4:
                    t = time.perf_counter()
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=prec == "bf16"):
                    out = m(x)
                loss = F.cross_entropy(out.float(), y)
                opt.zero_grad()
                loss.backward()
                opt.step()
            rate = 80 / (time.perf_counter() - t)
            layout = "channels_last" if cl else "contiguous"
            print(f"{prec} {layout}: {rate:.1f} img/s", flush=True)


if __name__ == "__main__":
    main()
