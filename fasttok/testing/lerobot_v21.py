"""Write the LeRobot v2.1 layout (one parquet per episode), actions only.

``data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet``,
``meta/episodes.jsonl``, ``meta/tasks.jsonl``, ``meta/episodes_stats.jsonl``
(no quantiles). It exists so that the v2.1 reader can be tested against the
documented layout (a fixture, hence fasttok.testing); new datasets are written as v3.0 by
:mod:`fasttok.writers.lerobot`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from fasttok.artifacts import atomic_directory, write_json_atomic
from fasttok.episodes import Episodes
from fasttok.errors import InputError
from fasttok.writers import ProgressCallback, WriteResult
from fasttok.writers.lerobot import (
    LEROBOT_DIR,
    V21_DATA_PATH,
    _episode_tasks,
    _features,
    _frame_table,
    _iter_float32,
    _require_fps,
)
from fasttok.writers.lerobot_stats import episode_stats


def write_lerobot_v21(
    episodes: Episodes,
    out: str | Path,
    *,
    chunks_size: int = 1000,
    list_type: Literal["fixed_size_list", "list", "large_list"] = "list",
    task: str | None = None,
    names: Any = "from-episodes",
    on_episode: ProgressCallback | None = None,
) -> WriteResult:
    """Write ``episodes`` in the LeRobot v2.1 layout (one parquet per episode), atomically.

    ``list_type`` picks the arrow type of the action column (the ``datasets``
    library writes ``list``); ``names`` overrides the action feature's
    ``names`` entry verbatim (e.g. ``{"motors": [...]}`` or None).
    """
    fps = _require_fps(episodes)
    if chunks_size < 1:
        raise InputError("chunks_size must be ≥ 1")
    import pyarrow.parquet as pq

    d = episodes.action_dim
    task_ids: dict[str, int] = {}
    ep_lines: list[str] = []
    stat_lines: list[str] = []
    total = 0
    out = Path(out)
    with atomic_directory(out, LEROBOT_DIR) as tmp:
        n = 0
        for a32, text in zip(_iter_float32(episodes), _episode_tasks(episodes, task)):
            if a32.shape[0] == 0:
                continue
            t_index = task_ids.setdefault(text, len(task_ids))
            path = tmp / V21_DATA_PATH.format(episode_chunk=n // chunks_size, episode_index=n)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(_frame_table(a32, n, total, t_index, fps, list_type), path)
            t = int(a32.shape[0])
            ep_lines.append(json.dumps({"episode_index": n, "tasks": [text], "length": t}))
            stat_lines.append(json.dumps({"episode_index": n, "stats": {"action": episode_stats(a32, quantiles=False)}}))
            total += t
            n += 1
            if on_episode is not None:
                on_episode(n)
        if n == 0:
            raise InputError(f"{episodes.source}: no non-empty episodes to write")
        meta = tmp / "meta"
        meta.mkdir()
        (meta / "episodes.jsonl").write_text("\n".join(ep_lines) + "\n")
        (meta / "episodes_stats.jsonl").write_text("\n".join(stat_lines) + "\n")
        (meta / "tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n" for t, i in task_ids.items()))
        features = _features(d, list(episodes.dim_names))
        if names != "from-episodes":
            features["action"]["names"] = names
        info = {
            "codebase_version": "v2.1",
            "robot_type": None,
            "total_episodes": n,
            "total_frames": total,
            "total_tasks": len(task_ids),
            "total_videos": 0,
            "total_chunks": (n + chunks_size - 1) // chunks_size,
            "chunks_size": chunks_size,
            "fps": fps,
            "splits": {"train": f"0:{n}"},
            "data_path": V21_DATA_PATH,
            "video_path": None,
            "features": features,
        }
        write_json_atomic(meta / "info.json", info)
    return WriteResult(str(out), "lerobot-v2.1", n, total, d, fps, list(episodes.dim_names), ["actions stored as float32"])
