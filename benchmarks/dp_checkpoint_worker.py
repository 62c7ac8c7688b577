"""Worker of ``bench_dp_checkpoint.py``, run in the Diffusion Policy fork's venv: checks fte's
checkpoint adapter's observation mapping (``fte/env/workers/_dp_checkpoint.py``) against their
own ``SpotZarrImageDataset`` (what training fed the policy).

    python dp_checkpoint_worker.py --fork FORK --zarr dataset.zarr --adapter-dir src/fte/env/workers

For a sample inside an episode and the first sample of each episode (their sampler pads the
history with the first frame, as fte's rollout repeats the first observation), the observation
history is cut from the zarr's raw arrays the way fte's environment returns it
(``rgb_images_0`` ``(To, H, W, 3)`` uint8, ``lowdim_ee_states`` ``(To, 10)``, ...), passed
through the adapter's ``obs_sources`` / ``policy_observation``, and compared with
``dataset[i]["obs"]``. Prints one JSON object (the last line of stdout).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import traceback


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fork", required=True, type=pathlib.Path)
    ap.add_argument("--zarr", required=True, type=pathlib.Path)
    ap.add_argument("--adapter-dir", required=True, type=pathlib.Path)
    a = ap.parse_args(argv)
    sys.path.insert(0, str(a.fork.resolve()))
    sys.path.insert(0, str(a.adapter_dir.resolve()))
    out: dict = {"ok": False}
    try:
        import hydra
        import numpy as np
        import zarr
        from omegaconf import OmegaConf

        import _dp_checkpoint as dp

        OmegaConf.register_new_resolver("eval", eval, replace=True)
        cfg = OmegaConf.load(a.fork / "push_pick_place_task.yaml")
        cfg.task.dataset.zarr_path = str(a.zarr)
        cfg.task.dataset.use_cache = False
        OmegaConf.resolve(cfg)
        ds = hydra.utils.instantiate(cfg.task.dataset)
        sm = OmegaConf.to_container(cfg.policy.shape_meta)["obs"]
        root = zarr.open(str(a.zarr), mode="r")
        raw = {k: root["data"][k] for k in root["data"].array_keys()}
        sources = dp.obs_sources(sm, raw.keys())
        out["sources"] = sources
        to = int(ds.n_obs_steps)
        idx = ds.indices
        unpadded = [i for i in range(len(idx)) if idx[i][2] == 0]
        inner = unpadded[len(unpadded) // 2:][:1]  # a window with no padding, mid-episode
        firsts = [i for i in range(len(idx)) if idx[i][2] == ds.pad_before][:2]  # episode starts
        rows = []
        for i in inner + firsts:
            bs, be, ss, se = (int(v) for v in idx[i])
            # fte's history: the frames before the window's first real one repeat it (episode start)
            t = [bs + max(0, k - ss) for k in range(to)]
            obs = {k: np.stack([arr[j] for j in t]) for k, arr in raw.items() if k in sources.values()}
            mine = dp.policy_observation(obs, sm, sources)
            theirs = {k: v.numpy() for k, v in ds[i]["obs"].items()}
            diffs = {k: float(np.abs(mine[k].astype(np.float64) - theirs[k]).max()) for k in sm}
            shapes = {k: [list(mine[k].shape), list(theirs[k].shape)] for k in sm}
            rows.append({"index": i, "padded": ss > 0, "frames": t, "max_abs_diff": diffs, "shapes": shapes,
                         "dtypes": {k: [str(mine[k].dtype), str(theirs[k].dtype)] for k in sm}})
        out["samples"] = rows
        out["ok"] = all(max(r["max_abs_diff"].values()) == 0.0 and all(s[0] == s[1] for s in r["shapes"].values())
                        for r in rows) and bool(rows)
    except Exception as e:
        out["error"] = f"{type(e).__name__}: {e}"
        out["traceback"] = traceback.format_exc(limit=6)
    print(json.dumps(out))
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
