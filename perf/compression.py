"""Choose the frame codec by measurement: bytes per 128x128 frame, encode and decode time per frame.

    .venv/bin/python perf/compression.py --scenes 4

Frames are real dataset frames (the first scenes of a default dataset). Each codec writes them into an
HDF5 dataset chunked per frame, as the dataset does, and reads them back.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from walker.config import GenConfig
from walker.scene import decode_frame, make_scene
from worldgen import Renderer


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--size", type=int, default=128)
    a = ap.parse_args()
    cfg = GenConfig(scenes=a.scenes, size=a.size, compression="none")
    with Renderer(cfg.render) as r:
        frames = np.stack([decode_frame(f, "none", a.size) for i in range(a.scenes)
                           for f in make_scene(cfg, i, r).frames])
    n = len(frames)
    print(f"{n} frames of {a.size}x{a.size}x3 ({frames[0].nbytes} bytes raw)\n")
    print("| codec | bytes/frame | ratio | write ms/frame | read ms/frame | 6000x100 frames |")
    print("|---|---|---|---|---|---|")
    codecs = [("none", {}), ("lzf", {"compression": "lzf"})]
    codecs += [(f"gzip {lv}", {"compression": "gzip", "compression_opts": lv}) for lv in (1, 4, 6, 9)]
    codecs += [(f"shuffle+gzip {lv}", {"compression": "gzip", "compression_opts": lv, "shuffle": True}) for lv in (4,)]
    with tempfile.TemporaryDirectory() as d:
        for name, kw in codecs:
            p = Path(d) / "c.h5"
            t = time.perf_counter()
            with h5py.File(p, "w") as h:
                ds = h.create_dataset("images", shape=frames.shape, dtype=np.uint8, chunks=(1, *frames.shape[1:]), **kw)
                for i in range(n):
                    ds[i] = frames[i]
            tw = (time.perf_counter() - t) / n
            size = p.stat().st_size / n
            t = time.perf_counter()
            with h5py.File(p, "r") as h:
                for i in range(n):
                    _ = h["images"][i]
            tr = (time.perf_counter() - t) / n
            total = size * 600_000 / 2**30
            print(f"| {name} | {size:,.0f} | {frames[0].nbytes / size:.1f} | {tw * 1e3:.2f} | {tr * 1e3:.2f} | {total:.1f} GiB |")


if __name__ == "__main__":
    main()
