"""Encode throughput of the CPU-default frozen encoders.

    .venv/bin/python benchmarks/encoders.py [--repeats 7]

* ``space-to-depth`` at the default data geometry: 2 cameras of 64×64 side by side (a
  64×128 frame), 5 sampled frames per window (17 raw frames, stride 4), batch 8: frames/s
  of encode and of decode.
* ``minilm``: prompts/s for batches of 1 and 8 prompts made with the default prompt
  template (max_len 32), and for the same 8 prompts served by ``TextEmbeddingCache``
  (all hits).

Medians of ``--repeats`` runs after one warm-up.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch
from _timing import median_seconds as timed  # noqa: E402  (benchmarks/ is on sys.path)

from wamkit.components.codecs.fixed import SpaceToDepth
from wamkit.components.text import MiniLMText, TextEmbeddingCache
from wamkit.core.config.sections import DataConfig

TASKS = ["push the puck to the goal", "open the drawer", "close the window", "press the button from the top",
         "pick up the red block and place it in the bin", "turn the faucet left", "slide the plate into the rack",
         "reach the green target"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs")

    d = DataConfig()
    h, w = d.image_size
    t = 1 + (d.num_frames - 1) // d.video_stride
    b = 8
    codec = SpaceToDepth.build(SpaceToDepth.Config(), None)
    video = torch.rand(b, 3, t, h, w * len(d.cameras)) * 2 - 1
    with torch.no_grad():
        z = codec.encode(video)
        enc = timed(lambda: codec.encode(video), args.repeats)
        dec = timed(lambda: codec.decode(z), args.repeats)
    print(f"space-to-depth  video {tuple(video.shape)} -> latents {tuple(z.shape)}")
    print(f"space-to-depth  encode {b * t / enc:,.0f} frames/s ({enc * 1e3:.2f} ms / batch), "
          f"decode {b * t / dec:,.0f} frames/s ({dec * 1e3:.2f} ms / batch)")

    t0 = time.perf_counter()
    text = MiniLMText.build(MiniLMText.Config(), None)
    print(f"minilm          build {time.perf_counter() - t0:.2f} s (transformers import included)")
    prompts = [d.prompt_template.format(task=task) for task in TASKS]
    lens = [len(x) for x in text.tokenizer(prompts)["input_ids"]]
    print(f"minilm          prompt tokens {min(lens)}-{max(lens)} (max_len {text.max_len})")
    for n in (1, 8):
        s = timed(lambda: text.encode(prompts[:n]), args.repeats)
        print(f"minilm          batch {n}: {n / s:,.1f} prompts/s ({s * 1e3:.1f} ms / batch)")
    with tempfile.TemporaryDirectory() as root:
        cache = TextEmbeddingCache(root, text)
        cache.encode(prompts)
        s = timed(lambda: cache.encode(prompts), args.repeats)
        print(f"minilm + cache  batch 8, all hits: {8 / s:,.0f} prompts/s ({s * 1e3:.2f} ms / batch)")


if __name__ == "__main__":
    main()
