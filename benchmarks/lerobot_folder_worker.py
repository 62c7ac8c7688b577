"""Worker of ``bench_lerobot_folder.py``, run in lerobot's venv: checks fte's LeRobot-folder adapter's
observation mapping (``fte/env/workers/_lerobot_folder.py``) against lerobot's own
``LeRobotDataset`` reading fte's LeRobot export (what lerobot's training fed the policy).

    python lerobot_folder_worker.py --folder PRETRAINED --run FTE_OUTPUT --frames FRAMES.npz --adapter-dir src/fte/env/workers

For a few frames, the observation fte's environment would return is cut from the same run's
``dataset.zarr`` (by the driver, with fte's zarr: ``FRAMES.npz`` holds ``index``, ``channel_order``
and every ``data/`` array at those rows: ``rgb_images_*`` uint8 in the zarr's channel order, BGR
for the examples; ``lowdim_*``), mapped by the adapter's ``feature_sources`` / ``features_observation`` to the
policy's ``input_features`` (from its ``config.json``), and compared with ``dataset[i]``: the
states must be equal, the images agree up to the export's video compression, and much worse with
the channels left unswapped (the control; not for a gray camera, whose channels are equal). Then the folder is loaded by the adapter and called
once. Prints one JSON object (the last line of stdout).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
import traceback


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folder", required=True, type=pathlib.Path)
    ap.add_argument("--run", required=True, type=pathlib.Path, help="fte output with dataset.zarr and lerobot/")
    ap.add_argument("--frames", required=True, type=pathlib.Path)
    ap.add_argument("--adapter-dir", required=True, type=pathlib.Path)
    a = ap.parse_args(argv)
    sys.path.insert(0, str(a.adapter_dir.resolve()))
    out: dict = {"ok": False}
    try:
        import numpy as np
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        import _lerobot_folder as lr

        meta = json.loads((a.run / "lerobot" / "meta" / "fte.json").read_text())
        with np.load(a.frames, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        index, order = [int(i) for i in data.pop("index")], str(data.pop("channel_order"))
        info = {"observation": {k: {"shape": list(v.shape[1:])} for k, v in data.items()},
                "camera_names": dict(zip(meta["camera_keys"], meta["cameras"])),
                "object_names": meta["object_names"], "channel_order": order, "action_dim": 10, "task": "check"}
        cfg = json.loads((a.folder / "config.json").read_text())
        feats = {k: {"type": v["type"], "shape": v["shape"]} for k, v in cfg["input_features"].items()}
        src = lr.feature_sources(feats, info)
        out["sources"], out["channel_order"] = src, order
        ds = LeRobotDataset("fte/push-pick-place", root=a.run / "lerobot", video_backend="pyav")
        rows = []
        for j, i in enumerate(index):
            obs = {k: v[j] for k, v in data.items()}
            mine = lr.features_observation(obs, feats, src, to_rgb=order == "bgr")
            swapped = lr.features_observation(obs, feats, src, to_rgb=order != "bgr")
            theirs = {k: v.numpy() for k, v in ds[i].items() if k in feats}
            row = {"index": i}
            for k in feats:
                d = np.abs(mine[k].astype(np.float64) - theirs[k])
                if feats[k]["type"] == "VISUAL":
                    im = obs[src[k][0]]
                    row[k] = {"mean_abs": float(d.mean()), "max_abs": float(d.max()),
                              "mean_abs_unswapped": float(np.abs(swapped[k] - theirs[k]).mean()),
                              "gray": bool(np.array_equal(im[..., 0], im[..., 2]))}  # a swap changes nothing
                else:
                    row[k] = {"max_abs": float(d.max())}
            rows.append(row)
        out["frames"] = rows
        ok = True
        for r in rows:
            for k, v in r.items():
                if k == "index":
                    continue
                if "mean_abs_unswapped" in v:
                    ok &= v["mean_abs"] < 0.02 and (v["gray"] or v["mean_abs_unswapped"] > 2 * v["mean_abs"])
                else:
                    ok &= v["max_abs"] == 0.0
        t0 = time.perf_counter()
        pol = lr.load(a.folder, {**info, "observation": {**info["observation"]}}, threads=2)
        out["load_s"] = round(time.perf_counter() - t0, 2)
        out["n_params"], out["processors"] = pol.n_params, pol.processors
        hist = {k: v[:1] for k, v in data.items()}
        t0 = time.perf_counter()
        act = pol(hist)
        out["first_call_s"] = round(time.perf_counter() - t0, 3)
        out["action_shape"], out["action_finite"] = list(act.shape), bool(np.isfinite(act).all())
        ok &= act.shape == (1, 10) and out["action_finite"]
        out["ok"] = bool(ok)
    except Exception as e:
        out["error"] = f"{type(e).__name__}: {e}"
        out["traceback"] = traceback.format_exc(limit=6)
    print(json.dumps(out))
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
