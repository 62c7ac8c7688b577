"""Read a finished output back before it is published: a file that does not open, or whose
parts disagree on their lengths, is never renamed into place."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import FteError

__all__ = ["verify_output"]


def verify_output(name: str, tmp: Path) -> None:
    """Check the finished temporary ``tmp`` of output ``name`` (demos.h5, dataset.zarr, lerobot).

    Raises
    ------
    FteError
        Naming the output and what does not read back.
    """
    try:
        if name.endswith(".h5"):
            _h5(tmp)
        elif name.endswith(".zarr"):
            _zarr(tmp)
        elif name == "lerobot":
            _lerobot(tmp)
    except FteError:
        raise
    except Exception as e:  # anything that does not read back
        raise FteError(f"{name}: the finished output does not read back ({type(e).__name__}: {e}); nothing published") from e


def _h5(tmp: Path) -> None:
    import h5py

    with h5py.File(tmp, "r") as f:
        data = f["data"]
        total = sum(int(g.attrs["num_samples"]) for g in data.values())
        if total != int(data.attrs["total"]):
            raise FteError(f"demos.h5: {total} samples in the demos but data.attrs['total'] = {data.attrs['total']}")


def _zarr(tmp: Path) -> None:
    import zarr

    root = zarr.open_group(str(tmp), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][:]
    n = int(ends[-1]) if len(ends) else 0
    for k, a in root["data"].arrays():
        if a.shape[0] != n:
            raise FteError(f"dataset.zarr: data/{k} has {a.shape[0]} rows, episode_ends says {n}")


def _lerobot(tmp: Path) -> None:
    import pyarrow.parquet as pq

    info = json.loads((tmp / "meta" / "info.json").read_text())
    rows = sum(pq.ParquetFile(p).metadata.num_rows for p in sorted((tmp / "data").rglob("*.parquet")))
    eps = sum(pq.ParquetFile(p).metadata.num_rows for p in sorted((tmp / "meta" / "episodes").rglob("*.parquet")))
    if rows != info["total_frames"] or eps != info["total_episodes"]:
        raise FteError(f"lerobot: {rows} frames / {eps} episodes written, info.json says "
                       f"{info['total_frames']} / {info['total_episodes']}")
    for key, ft in info["features"].items():
        if ft.get("dtype") == "video":
            vids = list((tmp / "videos" / key).rglob("*.mp4"))
            if not vids or any(v.stat().st_size == 0 for v in vids):
                raise FteError(f"lerobot: video of {key} missing or empty")
