"""Times the reference Florence-2 vision tower + projector (what `Florence2Encoder::encode_image`
computes) for the tiny and base configurations with random weights, batch 1, 2 CPU threads —
the counterpart of `cargo bench --profile dev -p geomvla-model --bench florence2_vision`.

  /var/tmp/geomvla-venv/bin/python model/tools/florence2_vision_bench.py
"""

import os
import time

import torch
from transformers.models.florence2.modeling_florence2 import (
    Florence2MultiModalProjector,
    Florence2VisionBackbone,
)

from florence2_common import IMAGE_SIZE, config


def bench(name, iters):
    torch.manual_seed(7)
    cfg = config(name)
    tower = Florence2VisionBackbone(cfg.vision_config).eval()
    projector = Florence2MultiModalProjector(cfg).eval()
    s = IMAGE_SIZE[name]
    px = torch.sin(torch.arange(3 * s * s, dtype=torch.float32).reshape(1, 3, s, s) * 0.37)
    with torch.no_grad():
        out = projector(tower(px))
        times = []
        cpu0 = time.process_time()
        for _ in range(iters):
            t = time.perf_counter()
            projector(tower(px)).sum().item()
            times.append((time.perf_counter() - t) * 1e3)
    cpu = (time.process_time() - cpu0) * 1e3 / iters
    times.sort()
    mean = sum(times) / len(times)
    print(
        f"{name:5} {s}px -> {tuple(out.shape)}: median {times[len(times) // 2]:.1f} ms, "
        f"mean {mean:.1f} ms, min {times[0]:.1f} ms over {iters} runs; CPU time {cpu:.1f} ms per run"
    )


if __name__ == "__main__":
    torch.set_num_threads(2)
    print(f"Florence-2 vision tower (reference), batch 1, torch {torch.__version__} CPU, "
          f"{torch.get_num_threads()} threads")
    only = os.environ.get("FLORENCE2_BENCH")  # "tiny" or "base" runs one configuration
    if only in (None, "tiny"):
        bench("tiny", 20)
    if only in (None, "base"):
        bench("base", 3)
