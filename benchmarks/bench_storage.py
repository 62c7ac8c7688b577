"""Storage per rendered push-pick-place demo: MB and decoded-image PSNR for each storage option.

Renders N demos of the built-in ``push-pick-place`` example once (``fte synth ... --format dp-zarr
--format lerobot`` with ``output.h5_images: true``, two 240x320 cameras at 10 Hz; about 45 s per
demo on the 2-core machine), then re-encodes the same frames with every zarr image option, so all
rows see identical images. The lossless frames in demos.h5 are the PSNR reference (pooled MSE over
all frames of both cameras; ``min frame`` is the worst single frame). The anchor is what today's
main wrote by default: demos.h5 with images plus a Blosc zarr (images stored twice).

    python benchmarks/bench_storage.py [--demos 1] [--keep DIR]

Needs the ``datasets`` extra (imagecodecs) for the JPEG XL rows.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml


def du_mb(path: Path) -> float:
    if path.is_file():
        return path.stat().st_size / 1e6
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def psnr(ref: np.ndarray, got: np.ndarray) -> tuple[float, float]:
    """Pooled PSNR over all frames and the worst frame's, dB (8-bit peak)."""
    err = (ref.astype(np.float64) - got.astype(np.float64)) ** 2
    per = err.reshape(len(err), -1).mean(axis=1)
    pooled = err.mean()
    def f(m):
        return float("inf") if m == 0 else 10 * np.log10(255.0**2 / m)
    return f(pooled), f(per.max())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=int, default=1)
    ap.add_argument("--keep", type=Path, default=None, help="render into (or reuse) this directory")
    a = ap.parse_args()

    import h5py
    import zarr

    from fte.cli import main as fte_main
    from fte.io.episode import Episode
    from fte.io.image_codecs import image_compressor, register_codecs
    from fte.io.teleop_h5 import TeleopH5Writer
    from fte.io.zarr_dp import DPZarrWriter

    work = a.keep or Path(tempfile.mkdtemp(prefix="fte-bench-storage-"))
    out = work / "out"
    if not (out / "demos.h5").is_file():
        assert fte_main(["example", "write", "push-pick-place", str(work / "task")]) == 0
        cfg_path = work / "task" / "task.yaml"
        cfg = yaml.safe_load(cfg_path.read_text())
        cfg.setdefault("output", {})["h5_images"] = True
        cfg_path.write_text(yaml.safe_dump(cfg))
        t0 = time.perf_counter()
        rc = fte_main(["synth", str(cfg_path), "--out", str(out), "--num-demos", str(a.demos), "--format",
                       "dp-zarr", "--format", "lerobot", "--no-plots", "--quiet"])
        assert rc == 0
        print(f"rendered {a.demos} demo(s) in {time.perf_counter() - t0:.0f} s")
    n = a.demos

    # the reference: the lossless frames and poses of every demo, from demos.h5
    eps, ref = [], {}
    with h5py.File(out / "demos.h5", "r") as f:
        keys = sorted(f["data"], key=lambda k: int(k.split("_")[1]))
        cams = [k for k in f[f"data/{keys[0]}/obs"] if k.startswith("images_")]
        for k in keys:
            o = f[f"data/{k}/obs"]
            imgs = {c: o[c][()] for c in cams}
            eps.append(Episode(o["t"][:, 0], o["eef_pos"][()], o["eef_quat"][()], o["gripper"][:, 0], images=imgs))
    for c in cams:
        ref[c] = np.concatenate([e.images[c] for e in eps])
    frames = sum(e.n for e in eps) * len(cams)
    print(f"{n} demo(s), {frames} frames of {ref[cams[0]].shape[1]}x{ref[cams[0]].shape[2]} "
          f"({frames / n:.0f} per demo, cameras {cams})\n")

    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="fte-bench-storage-enc-", dir=work))
    # demos.h5 without images (the new default) from the same demos
    h5_plain = tmp / "plain.h5"
    with TeleopH5Writer(h5_plain) as w:
        for i, e in enumerate(eps):
            w.add_demo(f"demo_{i}", e.t, e.eef_pos, e.eef_quat_xyzw, e.gripper)
    h5_img_mb = du_mb(out / "demos.h5") / n
    h5_mb = du_mb(h5_plain) / n

    register_codecs()
    options = [("blosc", None)] + [("jpegxl", q) for q in (85, 90, 92, 95, 100)]
    zarr_mb = {}
    for codec, q in options:
        path = tmp / f"{codec}-{q}.zarr"
        t0 = time.perf_counter()
        with DPZarrWriter(path, cameras=cams, camera_keys=cams, image_compressor=image_compressor(codec, q)) as w:
            for e in eps:
                w.add_episode(e)
        enc = (time.perf_counter() - t0) / n
        z = zarr.open(str(path), mode="r")
        got = {c: z[f"data/rgb_{c}"][:] for c in cams}
        p, pmin = psnr(np.concatenate([ref[c] for c in cams]), np.concatenate([got[c] for c in cams]))
        mb = du_mb(path) / n
        zarr_mb[(codec, q)] = mb
        label = "zarr blosc (lossless, default)" if codec == "blosc" else \
            f"zarr jpegxl quality {q}" + (" (lossless)" if q == 100 else " (default quality)" if q == 92 else "")
        rows.append((label, mb, p, pmin, enc))

    # LeRobot videos (h264 crf 18, yuv420p) as the pipeline wrote them
    import json

    import av

    lr = out / "lerobot"
    meta = json.loads((lr / "meta" / "fte.json").read_text())
    video_of_key = {k: meta["video_keys"][c] for c, k in zip(meta["cameras"], meta["camera_keys"])}
    vids = {}
    for c in cams:
        with av.open(str(lr / "videos" / video_of_key[c] / "chunk-000" / "file-000.mp4")) as f:
            vids[c] = np.stack([fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)])
    p, pmin = psnr(np.concatenate([ref[c] for c in cams]), np.concatenate([vids[c] for c in cams]))
    lr_mb = du_mb(lr) / n
    rows.append(("lerobot/ (h264 crf 18 videos + parquet)", lr_mb, p, pmin, float("nan")))
    rows.append(("demos.h5 without images (default)", h5_mb, float("nan"), float("nan"), float("nan")))
    rows.append(("demos.h5 with images (output.h5_images: true)", h5_img_mb, float("inf"), float("inf"), float("nan")))

    print("| storage option | MB per demo | PSNR [dB] | min frame [dB] | encode s/demo |")
    print("|---|---|---|---|---|")
    for label, mb, p, pmin, enc in rows:
        ps = "lossless" if p == float("inf") else ("—" if np.isnan(p) else f"{p:.1f}")
        pm = "lossless" if pmin == float("inf") else ("—" if np.isnan(pmin) else f"{pmin:.1f}")
        es = "—" if np.isnan(enc) else f"{enc:.1f}"
        print(f"| {label} | {mb:.2f} | {ps} | {pm} | {es} |")

    anchor = h5_img_mb + zarr_mb[("blosc", None)]
    print("\nwhole run per demo (demos.h5 + dataset.zarr + lerobot/):")
    print(f"  anchor, today's main (h5 with images + blosc zarr + lerobot): {anchor + lr_mb:7.2f} MB")
    for label, z in [("default now (h5 without images + blosc zarr)", zarr_mb[("blosc", None)]),
                     ("jpegxl 92 (h5 without images + jpegxl zarr)", zarr_mb[("jpegxl", 92)])]:
        tot = h5_mb + z + lr_mb
        print(f"  {label:58s}: {tot:7.2f} MB   ratio {(anchor + lr_mb) / tot:5.1f}x")
    if a.keep is None:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
