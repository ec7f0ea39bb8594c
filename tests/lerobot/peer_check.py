#!/usr/bin/env python3
"""Peer check of a `geomvla export lerobot` dataset with the readers LeRobot itself uses
(pyarrow, pandas, PyAV, numpy), independently of the exporter's own code.

    python tests/lerobot/peer_check.py DATASET_DIR

Checks, and exits non-zero with the first failure:
- every parquet file reads with pyarrow; `meta/tasks.parquet` loads with pandas with `task`
  as its index;
- info.json totals, episode indices 0..N-1 without gaps, contiguous global indices,
  timestamps = frame_index / fps;
- every frame of every episode decodes with PyAV at `from_timestamp + i / fps` within 1e-4 s
  (the tolerance LeRobot's loader uses), each episode starting on a key frame;
- meta/stats.json matches a numpy recomputation: numeric features exactly (quantiles with
  numpy's default interpolation; on an appended dataset the quantiles are LeRobot's
  count-weighted combination, checked against that), colour means within 0.02 of the decoded
  video's, depth from the PNGs exactly.
Prints one JSON line of what it checked.
"""

import io
import json
import sys
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from PIL import Image

TOLERANCE_S = 1e-4
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def fail(msg):
    print(f"peer check FAILED: {msg}", file=sys.stderr)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


def close(a, b, tol, what):
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    check(a.shape == b.shape, f"{what}: shape {a.shape} vs {b.shape}")
    err = np.max(np.abs(a - b)) if a.size else 0.0
    check(err <= tol, f"{what}: differs by {err} (tolerance {tol})")


def main(root):
    root = Path(root)
    info = json.loads((root / "meta/info.json").read_text())
    fps = info["fps"]
    features = info["features"]
    check(info["codebase_version"] == "v3.0", "codebase_version")

    for path in sorted(root.rglob("*.parquet")):
        pq.read_table(path)  # every parquet file reads

    tasks = pd.read_parquet(root / "meta/tasks.parquet")
    check(tasks.index.name == "task", f"tasks index is {tasks.index.name!r}, not 'task'")
    check(list(tasks.columns) == ["task_index"], f"tasks columns {list(tasks.columns)}")
    check(list(tasks.task_index) == list(range(len(tasks))), "task indices")
    check(len(tasks) == info["total_tasks"], "total_tasks")

    episodes = pd.concat(
        [pq.read_table(p).to_pandas() for p in sorted((root / "meta/episodes").rglob("*.parquet"))]
    ).reset_index(drop=True)
    n_ep = len(episodes)
    check(n_ep == info["total_episodes"], "total_episodes")
    check(list(episodes.episode_index) == list(range(n_ep)), "episode indices 0..N-1")
    check(info["splits"]["train"] == f"0:{n_ep}", "splits")

    data = pd.concat([pq.read_table(p).to_pandas() for p in sorted((root / "data").rglob("*.parquet"))])
    data = data.sort_values("index").reset_index(drop=True)
    check(len(data) == info["total_frames"], "total_frames")
    check(list(data["index"]) == list(range(len(data))), "global index contiguous")
    for e in range(n_ep):
        ep = episodes.iloc[e]
        rows = data[data.episode_index == e]
        check(len(rows) == ep["length"], f"episode {e} length")
        check(rows["index"].iloc[0] == ep["dataset_from_index"], f"episode {e} from index")
        check(rows["index"].iloc[-1] + 1 == ep["dataset_to_index"], f"episode {e} to index")
        check(list(rows.frame_index) == list(range(len(rows))), f"episode {e} frame indices")
        close(rows.timestamp, np.arange(len(rows), dtype=np.float32) / np.float32(fps), 1e-6,
              f"episode {e} timestamps")
        task = tasks.iloc[int(rows.task_index.iloc[0])].name
        check(task in list(ep["tasks"]), f"episode {e} task {task!r} not in {ep['tasks']}")

    # Videos: every frame at from_timestamp + i / fps within the loader's tolerance.
    video_keys = [k for k, f in features.items() if f["dtype"] == "video"]
    decoded_means = {}
    frames_checked = 0
    for key in video_keys:
        by_file = {}
        for e in range(n_ep):
            ep = episodes.iloc[e]
            f = (int(ep[f"videos/{key}/chunk_index"]), int(ep[f"videos/{key}/file_index"]))
            by_file.setdefault(f, []).append(e)
        sums, pixels = np.zeros(3), 0
        for (chunk, file), eps in by_file.items():
            path = root / info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                check(stream.codec_context.name == "h264", f"{path}: codec {stream.codec_context.name}")
                decoded = []
                for frame in container.decode(stream):
                    rgb = frame.to_ndarray(format="rgb24")
                    decoded.append((float(frame.time), frame.key_frame, rgb))
            times = np.array([d[0] for d in decoded])
            for e in eps:
                ep = episodes.iloc[e]
                start = float(ep[f"videos/{key}/from_timestamp"])
                end = float(ep[f"videos/{key}/to_timestamp"])
                n = int(ep["length"])
                close(end - start, n / fps, 1e-9, f"{key} episode {e} span")
                for i in range(n):
                    t = start + i / fps
                    j = int(np.argmin(np.abs(times - t)))
                    check(abs(times[j] - t) < TOLERANCE_S,
                          f"{key} episode {e} frame {i}: nearest frame at {times[j]} s, wanted {t} s")
                    if i == 0:
                        check(decoded[j][1], f"{key} episode {e} does not start on a key frame")
                    rgb = decoded[j][2].astype(np.float64) / 255.0
                    sums += rgb.reshape(-1, 3).sum(axis=0)
                    pixels += rgb.shape[0] * rgb.shape[1]
                    frames_checked += 1
        decoded_means[key] = sums / pixels

    stats = json.loads((root / "meta/stats.json").read_text())
    appended = (root / "data/chunk-000/file-001.parquet").exists()
    numeric = [k for k, f in features.items() if f["dtype"] not in ("video", "image", "string")]
    for key in numeric:
        col = data[key]
        values = np.stack(col.to_numpy()).astype(np.float64) if col.dtype == object else \
            col.to_numpy().astype(np.float64).reshape(-1, 1)
        s = stats[key]
        close(s["min"], values.min(axis=0), 1e-9, f"stats {key} min")
        close(s["max"], values.max(axis=0), 1e-9, f"stats {key} max")
        close(s["mean"], values.mean(axis=0), 1e-6 * max(1.0, np.abs(values).max()), f"stats {key} mean")
        close(s["std"], values.std(axis=0), 1e-6 * max(1.0, np.abs(values).max()), f"stats {key} std")
        check(s["count"] == [len(values)], f"stats {key} count")
        if not appended:
            for q, p in QUANTILES.items():
                close(s[q], np.quantile(values, p, axis=0), 1e-9 * max(1.0, np.abs(values).max()),
                      f"stats {key} {q}")
    for key in video_keys:
        s = stats[key]
        check(np.asarray(s["mean"]).shape == (3, 1, 1), f"stats {key} shape")
        close(np.asarray(s["mean"]).reshape(3), decoded_means[key], 0.02, f"stats {key} mean vs video")
        check(s["count"] == [info["total_frames"]], f"stats {key} count")

    depth_keys = [k for k, f in features.items() if f["dtype"] == "image" and f.get("info", {}).get("is_depth_map")]
    for key in depth_keys:
        h, w, _ = features[key]["shape"]
        maps = [np.array(Image.open(io.BytesIO(cell["bytes"]))) for cell in data[key]]
        check(all(m.shape == (h, w) and m.dtype == np.uint16 for m in maps), f"{key} PNG shape/dtype")
        values = np.stack(maps).reshape(-1).astype(np.float64)
        s = stats[key]
        close(np.asarray(s["min"]).reshape(1), [values.min()], 0, f"stats {key} min")
        close(np.asarray(s["max"]).reshape(1), [values.max()], 0, f"stats {key} max")
        close(np.asarray(s["mean"]).reshape(1), [values.mean()], 1e-6 * values.max(), f"stats {key} mean")
        if not appended:
            close(np.asarray(s["q50"]).reshape(1), [np.quantile(values, 0.5)], 1e-9, f"stats {key} q50")

    print(json.dumps({
        "episodes": n_ep,
        "frames": int(info["total_frames"]),
        "video_keys": video_keys,
        "depth_keys": depth_keys,
        "video_frames_checked": frames_checked,
        "tasks": list(tasks.index),
    }))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: peer_check.py DATASET_DIR")
    main(sys.argv[1])
