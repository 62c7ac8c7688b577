"""Every array of a run's outputs, read with the consumer libraries (h5py, zarr, pyarrow, PyAV),
for comparing two runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _h5(path: Path) -> dict:
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        def visit(k, o):
            if isinstance(o, h5py.Dataset):
                out[k] = o[()]
            out[k + "@"] = {a: np.asarray(v).tolist() if not isinstance(v, (str, bytes)) else v
                            for a, v in o.attrs.items()}
        f.visititems(visit)
        out["data@"] = {a: str(v) for a, v in f["data"].attrs.items()}
    return out


def _zarr(path: Path) -> dict:
    import zarr

    from fte.io.image_codecs import register_codecs

    register_codecs()
    z = zarr.open_group(str(path), mode="r")
    out = {"@": dict(z.attrs)}
    for g in ("data", "meta"):
        for k, a in z[g].arrays():
            out[f"{g}/{k}"] = a[:]
            out[f"{g}/{k}@"] = dict(a.attrs)
    return out


def _lerobot(root: Path) -> dict:
    import av
    import pyarrow.parquet as pq

    out = {}
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        rel = str(p.relative_to(root))
        if p.suffix == ".parquet":
            out[rel] = pq.read_table(p).to_pylist()
        elif p.suffix == ".json":
            out[rel] = json.loads(p.read_text())
        elif p.suffix == ".mp4":
            with av.open(str(p)) as c:
                out[rel] = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
    return out


def read_outputs(out: Path) -> dict:
    """{file: {name: array or metadata}} of demos.h5, dataset.zarr, lerobot/ and metrics.json's numbers."""
    out = Path(out)
    res = {"demos.h5": _h5(out / "demos.h5")}
    if (out / "dataset.zarr").exists():
        res["dataset.zarr"] = _zarr(out / "dataset.zarr")
    if (out / "lerobot").exists():
        res["lerobot"] = _lerobot(out / "lerobot")
    m = json.loads((out / "metrics.json").read_text())
    res["metrics.json"] = {"summary": m["summary"], "per_demo": m.get("per_demo"),
                           "collision_rate": m.get("collision_rate")}
    return res


def differences(a: dict, b: dict, where: str = "") -> list[str]:
    """Names of everything that differs between two :func:`read_outputs` trees (exactly)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}/{k}: only in one" for k in sorted(set(a) ^ set(b), key=str)]
        for k in sorted(set(a) & set(b), key=str):
            out += differences(a[k], b[k], f"{where}/{k}")
        return out
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        same = np.shape(a) == np.shape(b) and np.array_equal(np.asarray(a), np.asarray(b))
    else:
        same = a == b
    return [] if same else [where]
