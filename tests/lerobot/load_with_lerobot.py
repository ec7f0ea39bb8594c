#!/usr/bin/env python3
"""Loads a `geomvla export lerobot` dataset with `lerobot` itself (not run in CI: torch is
several GB). In a venv with `pip install lerobot==0.4.4` (the newest for Python 3.11):

    python tests/lerobot/load_with_lerobot.py DATASET_DIR [pyav] [torchcodec]

(torchcodec needs the system's FFmpeg libraries, e.g. Debian's `ffmpeg` package.) Offline (HF_HUB_OFFLINE=1, HF_HOME and HF_LEROBOT_HOME in a temporary directory), it opens
`LeRobotDataset("local/NAME", root=DIR, video_backend="pyav")`, checks the episode and frame
counts against meta/info.json, and indexes the first and last frame of every episode, checking
their episode and frame indices, timestamps and image shapes. Prints what it loaded.
"""

import json
import os
import sys
import tempfile
from pathlib import Path

home = tempfile.mkdtemp(prefix="lerobot-home-")
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["HF_HOME"] = home
os.environ["HF_LEROBOT_HOME"] = os.path.join(home, "lerobot")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def main(root, backend):
    root = Path(root).resolve()
    info = json.loads((root / "meta/info.json").read_text())
    ds = LeRobotDataset(f"local/{root.name}", root=root, video_backend=backend)
    assert ds.num_episodes == info["total_episodes"], (ds.num_episodes, info["total_episodes"])
    assert ds.num_frames == info["total_frames"], (ds.num_frames, info["total_frames"])
    assert len(ds) == info["total_frames"]
    print(f"lerobot ({backend}) loaded {root}: {ds.num_episodes} episodes, {ds.num_frames} frames, "
          f"fps {ds.fps}, cameras {ds.meta.camera_keys}")
    for e in range(ds.num_episodes):
        ep = ds.meta.episodes[e]
        first, last = ep["dataset_from_index"], ep["dataset_to_index"] - 1
        for idx, frame_index in ((first, 0), (last, ep["length"] - 1)):
            item = ds[idx]
            assert int(item["episode_index"]) == e, (idx, item["episode_index"], e)
            assert int(item["frame_index"]) == frame_index, (idx, item["frame_index"])
            assert abs(float(item["timestamp"]) - frame_index / ds.fps) < 1e-4
            for key in ds.meta.video_keys:
                h, w, c = ds.meta.features[key]["shape"]
                assert tuple(item[key].shape) == (c, h, w), (key, item[key].shape)
        state = item["observation.state"]
        print(f"  episode {e}: {ep['length']} frames, task {item['task']!r}, "
              f"last state[:3] {[round(float(v), 4) for v in state[:3]]}, "
              f"{len(ds.meta.video_keys)} camera frames decoded at both ends")
    print("ok")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: load_with_lerobot.py DATASET_DIR [pyav] [torchcodec]")
    for backend in sys.argv[2:] or ["pyav"]:
        main(sys.argv[1], backend)
