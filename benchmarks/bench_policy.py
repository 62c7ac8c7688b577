"""The paper's table at policy level: the same policy trained on each synthesis method's data,
scored closed-loop on the same held-out instances (issue 19, parts 2 and 3).

For each task (``--tasks``) and method (``--methods``):

1. **data**: ``fte synth --example TASK --method METHOD --num-demos N --seed 0 --no-render
   --format dp-zarr --keep-failed`` (low-dimensional; every method draws the same N instances
   of the same seed: ``--keep-failed`` keeps a demo that fails its task, flagged, instead of
   redrawing it; the policy trains on all of them. A draw the *robot* cannot run (IK, joint
   speed, arm collisions) is still redrawn, up to ``robot.max_redraws`` times, then dropped:
   those instances differ between methods, and a method may hold fewer than N demos, as
   push-pick-place's planner does, 231: the data table says how many and ``metrics.json``'s
   ``robot.redraws`` how many were redrawn);
2. **policy**: robomimic's BC-MLP (``benchmarks/robomimic_worker.py``, run by ``--python``, a
   venv with ``benchmarks/requirements-policy.txt``) on the data's ``dataset.zarr`` (the
   control-rate dataset the environment's observations are rows of): 2 observation frames in,
   a chunk of 8 absolute end-effector targets out (executed as the dataset's delta actions), the
   control step as an input (the worker's docstring says why); one per training seed
   (``--seeds``), ``--steps`` gradient steps;
3. **evaluation**: ``fte policy-eval TASK --policy benchmarks/robomimic_worker.py:RobomimicPolicy
   --policy-arg ckpt=SEED_DIR --policy-python PYTHON --episodes 50 --no-render``: the held-out
   instances 0..49 (instance seed ``synth.seed + 1000003``, disjoint from the data's), the policy
   served from its venv through :mod:`fte.env.remote`. Here one environment per task is built
   once and :func:`fte.env.evaluate.evaluate_policy` (what ``fte policy-eval`` runs) is called
   per policy, so the 50 instances are synthesized once per task instead of once per row; the
   command above gives the same episodes (checked: ``--check-cli``).

``--obs image``: the same policy on camera images and the robot's own state (``lowdim_ee_states``,
``lowdim_joint_states``; no object poses): the example re-written under ``--work`` with only
``--cameras`` at ``--image-size`` (:func:`image_task`), the data synthesized with ``--render``,
robomimic's ShallowConv + spatial-softmax encoder per camera (``--encoder resnet18 --cuda`` on a
GPU), the current frame of each camera, evaluation with rendering (``fte policy-eval TASK.yaml
--render``). Default work ``/tmp/bench_policy_image``, table ``policy_table_image.md``.

Everything is written under ``--work`` (default ``/tmp/bench_policy``) and skipped when already
there (resumable: ``data/dataset.zarr``, ``seed_<s>/model.pth``, ``seed_<s>/eval/results.json``);
the table is rebuilt from whatever rows exist: ``--table`` (markdown) and its ``.json``.

Statistics (:func:`summarize`), per task and method over the seeds' episodes:

- **success**: per seed k/50 with its Wilson 95 % interval (:func:`fte.env.evaluate.wilson_interval`);
  pooled over seeds, the pooled count's Wilson interval (seeds x instances as trials);
- **writing error** (write-a) and **collision rates** (end effector / arm with the density
  field): the mean over seeds and instances, with a 95 % percentile bootstrap interval over the
  instances (the per-instance mean over seeds resampled; the training seeds' spread is reported
  beside it as the per-seed range);
- **comparison** against ``fte`` (``--reference``), :func:`paired`: the per-instance difference
  of the seed-averaged metric (the same instance in both), its mean and paired-bootstrap 95 %
  interval, and the Welch interval over the training seeds (the one that counts training noise),
  for success and writing error.

Run (the full table, in the background, resumable)::

    nice python benchmarks/bench_policy.py --python /tmp/rm-venv/bin/python
    # one row: --tasks write-a --methods trajopt --seeds 0 ; rebuild the table only: --table-only
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

ROOT = Path(__file__).resolve().parent.parent
WORKER = ROOT / "benchmarks" / "robomimic_worker.py"
POLICY_SPEC = f"{WORKER}:RobomimicPolicy"
TASKS = ("write-a", "sweep", "push-pick-place")
METHODS = ("fte", "fte-oa", "trajopt", "planner", "mplib")
#: The paper's policy-level writing error (write-a), for the README's comparison.
PAPER_WRITING_ERROR = {"fte": 0.078, "trajopt": 0.129, "mplib": 0.170}


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _run(cmd: list, log: Path) -> float:
    """Run ``cmd`` (its output appended to ``log``); raise on failure. Returns the wall time, s."""
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    with open(log, "a") as f:
        f.write("$ " + " ".join(map(str, cmd)) + "\n")
        f.flush()
        r = subprocess.run([str(c) for c in cmd], stdout=f, stderr=subprocess.STDOUT, env=env)
    if r.returncode:
        raise RuntimeError(f"{cmd[:4]} failed (exit {r.returncode}); see {log}")
    return time.perf_counter() - t0


#: Low-dimensional keys the image policy sees beside its cameras (no object poses: those it must see).
IMAGE_PROPRIO = ("lowdim_ee_states", "lowdim_joint_states")


def image_task(a, task: str) -> Path:
    """``--obs image``: the example ``task`` written under ``--work`` with a CPU-sized rig, the
    example's cameras named by ``--cameras`` at ``--image-size`` (H W; the hand camera's
    intrinsics scaled to it and rendered at that size, not at its sensor's), and only dp-zarr
    output. Everything else (objects, perturbations, seed, robot) is the example's, so the data
    and the held-out instances are the low-dimensional rows' instances."""
    import yaml

    from fte.config import CameraConfig
    from fte.examples import write_example

    d = a.work / task / "task"
    path = d / "task.yaml"
    if path.is_file():
        return path
    src = write_example(task, d / "example", scene_assets=False)
    raw = yaml.safe_load(src.read_text())
    h, w = a.image_size
    cams = []
    for c in raw.get("cameras", []):
        if c["name"] not in a.cameras:
            continue
        size = (c.get("height", CameraConfig.model_fields["height"].default),
                c.get("width", CameraConfig.model_fields["width"].default))
        if size == (h, w):  # the example's own rig (sensor, model)
            cams.append(c)
            continue
        if c.get("intrinsics") is not None:
            sw, sh = (c["sensor"]["width"], c["sensor"]["height"]) if c.get("sensor") else (c["width"], c["height"])
            fx, fy, cx, cy = c["intrinsics"]
            c["intrinsics"] = [fx * w / sw, fy * h / sh, cx * w / sw, cy * h / sh]
        c.pop("sensor", None)
        c["width"], c["height"] = w, h
        cams.append(c)
    missing = set(a.cameras) - {c["name"] for c in cams}
    if missing:
        raise SystemExit(f"--cameras: {task} has no camera {sorted(missing)} "
                         f"(it has {[c['name'] for c in raw.get('cameras', [])]})")
    raw["cameras"] = cams
    raw["expert"] = str((src.parent / raw["expert"]).resolve())
    raw.setdefault("output", {})["formats"] = ["dp-zarr"]
    raw.setdefault("render", {})["enabled"] = True
    tmp = path.with_suffix(".tmp")
    tmp.write_text(f"# {task} with the image policy's rig (benchmarks/bench_policy.py --obs image)\n" +
                   yaml.safe_dump(raw, sort_keys=False))
    os.replace(tmp, path)
    return path


def task_arg(a, task: str) -> str:
    """What ``fte synth`` / ``fte policy-eval`` / ``make_env`` are given for ``task``."""
    return str(image_task(a, task)) if a.obs == "image" else task


def synth_cmd(task: str, method: str, n: int, seed: int, out: Path, render: bool = False) -> list:
    src = ["--example", task] if not task.endswith((".yaml", ".yml")) else [task]
    return [sys.executable, "-m", "fte.cli", "synth", *src, "--method", method, "--num-demos", n,
            "--seed", seed, "--render" if render else "--no-render", "--format", "dp-zarr", "--keep-failed",
            "--no-plots", "--no-report", "--quiet", "--out", out]


@functools.lru_cache(maxsize=None)
def _example_config(task: str) -> dict:
    """fte's example ``task`` as ``fte synth --example`` writes its task.yaml (once per process)."""
    import tempfile

    import yaml

    from fte.examples import write_example

    with tempfile.TemporaryDirectory() as tmp:
        return yaml.safe_load(write_example(task, Path(tmp) / "ex", scene_assets=False).read_text())


def stale_example_keys(task: str, data: Path, ignore=()) -> list:
    """The top-level keys in which the example config a dataset was synthesized from
    (``data/example/task.yaml``, written by ``fte synth --example``) differs from fte's example
    now (an example changed since: the data under ``--work`` are not what the table claims)."""
    import yaml

    old = data / "example" / "task.yaml"
    if not old.is_file():
        return []
    new = _example_config(task)
    was = yaml.safe_load(old.read_text())
    return sorted(k for k in set(was) | set(new) if k not in ignore and was.get(k) != new.get(k))


def prepare_data(a, task: str, method: str) -> Path:
    """Synthesize and convert one method's dataset (skipped when there and made from the example
    as it is now)."""
    d = a.work / task / method
    d.mkdir(parents=True, exist_ok=True)
    data = d / "data"
    h5 = d / "robomimic.hdf5"
    if a.obs == "lowdim" and (data / "dataset.zarr" / "meta").is_dir():
        stale = stale_example_keys(task, data, ignore=("cameras", "render"))  # no images in these rows
        if stale:
            raise SystemExit(f"{data} was synthesized from another {task} config than fte's example now (it differs "
                             f"in {', '.join(stale)}): use another --work, or delete {d}")
    if not (data / "dataset.zarr" / "meta").is_dir():
        _log(f"{task} {method}: synthesizing {a.num_demos} demos")
        s = _run(synth_cmd(task_arg(a, task), method, a.num_demos, a.data_seed, data, a.obs == "image"),
                 d / "log.txt")
        (d / "synth_s.txt").write_text(f"{s:.1f}\n")
    n = json.loads((data / "metrics.json").read_text()).get("num_demos")
    if not n or n > a.num_demos:
        raise SystemExit(f"{data} holds {n} demos, not --num-demos {a.num_demos}: use another --work")
    if n < a.num_demos:  # a draw the robot cannot run is redrawn up to robot.max_redraws times, then dropped
        _log(f"{task} {method}: {n} of {a.num_demos} demos (the rest infeasible for the robot after its redraws; "
             "the data table says how many)")
    if not h5.is_file():
        keys = ["--keys", *IMAGE_PROPRIO, "rgb_"] if a.obs == "image" else []
        _run([a.python, WORKER, "convert", data / "dataset.zarr", h5, *keys], d / "log.txt")
    return h5


def data_digest(task_dir: Path, method: str) -> str:
    """SHA-256 of a method's dataset.zarr arrays (actions and observations, not the metadata)."""
    import hashlib

    import zarr

    z = zarr.open_group(str(task_dir / method / "data" / "dataset.zarr"), mode="r")
    h = hashlib.sha256()
    for k in ["meta/episode_ends"] + sorted(f"data/{k}" for k in z["data"].array_keys()):
        h.update(k.encode())
        h.update(np.ascontiguousarray(z[k][:]).tobytes())
    return h.hexdigest()


def same_data_as(a, task: str, method: str, methods) -> str | None:
    """An earlier method in ``methods`` whose dataset is identical to ``method``'s (write-a's fte and
    fte-oa: nothing near the board for the avoidance to avoid), else None."""
    dig = {m: data_digest(a.work / task, m) for m in methods[:methods.index(method) + 1]}
    for m in methods[:methods.index(method)]:
        if dig[m] == dig[method]:
            return m
    return None


def train_cmd(a, h5: Path, out: Path, seed: int) -> list:
    extra = (["--encoder", a.encoder] if a.obs == "image" else []) + (["--cuda"] if a.cuda else [])
    return [a.python, WORKER, "train", h5, out, "--seed", seed, "--steps", a.steps, "--batch-size", a.batch_size,
            "--hidden", *a.hidden, "--lr", a.lr, *extra]


def train(a, task: str, method: str, h5: Path, seed: int) -> Path:
    out = a.work / task / method / f"seed_{seed}"
    if not (out / "model.pth").is_file():
        _log(f"{task} {method} seed {seed}: training {a.steps} steps")
        _run(["nice", "-n", "10", *train_cmd(a, h5, out, seed)], a.work / task / method / "log.txt")
    return out


def policy_eval_cmd(a, task: str, ckpt: Path, out: Path) -> list:
    """The ``fte policy-eval`` command that gives one row's episodes."""
    return ["fte", "policy-eval", task_arg(a, task), "--policy", POLICY_SPEC, "--policy-arg", f"ckpt={ckpt}",
            "--policy-python", a.python, "--episodes", a.episodes, "--render" if a.obs == "image" else "--no-render",
            "--quiet", "--out", out]


def evaluate(a, env, task: str, ckpt: Path) -> dict:
    """One policy on the task's held-out instances 0 .. episodes-1; writes ``ckpt/eval/results.json``
    (what ``fte policy-eval`` writes there, less report.html)."""
    from fte.env.evaluate import evaluate_policy
    from fte.env.policies import load_policy

    path = ckpt / "eval" / "results.json"
    if path.is_file():
        return json.loads(path.read_text())
    _log(f"{task} {ckpt.parent.name} {ckpt.name}: evaluating on {a.episodes} instances")
    e = env.unwrapped
    pol = load_policy(POLICY_SPEC, env, {"ckpt": str(ckpt)}, python=a.python)
    try:
        t0 = time.perf_counter()
        ev = evaluate_policy(env, pol, a.episodes, 0, n_obs_steps=pol.n_obs_steps, n_action_steps=pol.n_action_steps)
        wall = time.perf_counter() - t0
    finally:
        pol.close()
    res = {"task": task, "policy": POLICY_SPEC, "policy_kwargs": {"ckpt": str(ckpt)}, "policy_python": str(a.python),
           "instance_seed": e.instance_seed, "seeds": list(range(a.episodes)), "render": a.obs == "image",
           "n_obs_steps": pol.n_obs_steps, "n_action_steps": pol.n_action_steps, "rate_hz": e.rate_hz,
           "max_steps": e.max_steps, "wall_time_s": wall, "summary": ev["summary"], "episodes": ev["episodes"],
           "command": " ".join(map(str, policy_eval_cmd(a, task, ckpt, ckpt / "eval")))}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    os.replace(tmp, path)
    s = ev["summary"]
    _log(f"  success {s['successes']}/{s['episodes']}" +
         (f", writing error {s['writing_error']['mean']:.3f}" if "writing_error" in s else "") + f" ({wall:.0f} s)")
    return res


def dump_instances(env, episodes: int, path: Path) -> dict:
    """The held-out instances' object poses (task frame: x, y, z m, yaw deg), for the per-instance
    diagnostics (written once per task)."""
    from scipy.spatial.transform import Rotation

    if path.is_file():
        return json.loads(path.read_text())
    e = env.unwrapped
    e.instances.prefetch(e.instance_seed, range(episodes))
    out = {}
    for i in range(episodes):
        ref = e.instances.get(e.instance_seed, i)
        out[str(i)] = {nm: [*map(float, m[:3, 3]), float(Rotation.from_matrix(m[:3, :3]).as_euler("xyz", degrees=True)[2])]
                       for nm, m in ref.initial_poses.items()}
        out[str(i)]["_start"] = [*map(float, ref.pos[0])]
    tmp = path.with_suffix(f".{os.getpid()}.tmp")  # two runs of the same task may write it at once
    tmp.write_text(json.dumps(out, indent=1))
    os.replace(tmp, path)
    return out


# -- statistics ---------------------------------------------------------------------------------


def bootstrap_mean_ci(x: np.ndarray, n_boot: int = 10000, seed: int = 0, level: float = 0.95) -> tuple:
    """Percentile bootstrap interval of the mean of ``x`` (n,), resampling its entries."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (n_boot, len(x)))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def _per_instance(rows: list, key: str) -> np.ndarray | None:
    """(seeds, instances) matrix of an episode metric (bool -> 0/1), instances in index order."""
    mats = []
    for r in rows:
        eps = sorted(r["episodes"], key=lambda e: e["instance_index"])
        if any(key not in e for e in eps):
            return None
        mats.append([float(e[key]) for e in eps])
    return np.asarray(mats) if mats else None


METRICS = (("success", "success"), ("writing_error", "writing error"), ("ee_collided", "EE collision"),
           ("arm_collided", "arm collision"))


def summarize(rows: list) -> dict:
    """One method's rows (one results.json per training seed) -> the table's statistics."""
    from fte.env.evaluate import wilson_interval

    out = {"seeds": [r["train_seed"] for r in rows], "episodes_per_seed": [len(r["episodes"]) for r in rows]}
    succ = [r["summary"]["successes"] for r in rows]
    n = [r["summary"]["episodes"] for r in rows]
    out["success_per_seed"] = [{"seed": r["train_seed"], "successes": s, "episodes": k, "rate": s / k,
                                "wilson95": list(wilson_interval(s, k))} for r, s, k in zip(rows, succ, n)]
    out["success_pooled"] = {"successes": int(sum(succ)), "episodes": int(sum(n)), "rate": sum(succ) / sum(n),
                             "wilson95": list(wilson_interval(sum(succ), sum(n)))}
    for key, _ in METRICS:
        m = _per_instance(rows, key)
        if m is None:
            continue
        inst = m.mean(axis=0)
        out[key] = {"mean": float(m.mean()), "ci95": list(bootstrap_mean_ci(inst)),
                    "per_seed": [float(v) for v in m.mean(axis=1)]}
    return out


def paired(rows: list, ref_rows: list, key: str) -> dict | None:
    """Method - reference difference of ``key``, two ways.

    ``mean_diff`` / ``ci95``: per instance, the seed-averaged metric's difference (the same
    instance in both), its mean and paired-bootstrap 95 % interval over the instances. This
    interval holds the policies fixed: it says nothing of how much another training run would
    move them. ``seed_ci95``: the difference of the per-seed means with Welch's 95 %
    t-interval over the training seeds (each seed's policy one sample; needs two seeds in
    each), the interval that counts training noise. write-a's fte and fte-oa data differ by
    1.5e-11 and their policies' writing errors by 0.03: only the seed-level interval covers 0.
    """
    a, b = _per_instance(rows, key), _per_instance(ref_rows, key)
    if a is None or b is None or a.shape[1] != b.shape[1]:
        return None
    d = a.mean(axis=0) - b.mean(axis=0)
    lo, hi = bootstrap_mean_ci(d, seed=1)
    out = {"mean_diff": float(d.mean()), "ci95": [lo, hi], "instances": int(len(d))}
    out["seed_ci95"] = list(welch_ci(a.mean(axis=1), b.mean(axis=1)))
    return out


def welch_ci(x: np.ndarray, y: np.ndarray, level: float = 0.95) -> tuple:
    """Welch's t-interval of ``mean(x) - mean(y)`` (scipy's ``ttest_ind(equal_var=False)``);
    (nan, nan) with fewer than two samples in either, the point itself when both spreads are 0."""
    from scipy import stats

    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2 or len(y) < 2:
        return float("nan"), float("nan")
    if x.var() + y.var() == 0:
        return float(x.mean() - y.mean()), float(x.mean() - y.mean())
    ci = stats.ttest_ind(x, y, equal_var=False).confidence_interval(confidence_level=level)
    return float(ci.low), float(ci.high)


# -- data diagnostics (part 4: what in a method's data helps or hurts) ---------------------------------


def data_stats(task_dir: Path, method: str) -> dict:
    """What the method's dataset looks like: the synthesis metrics (task success, validity,
    writing error, collisions of the data) and the motion the policy has to imitate."""
    d = task_dir / method / "data"
    out: dict = {}
    mp = d / "metrics.json"
    if mp.is_file():
        m = json.loads(mp.read_text())
        s = m.get("summary", {})
        for k in ("task_success", "valid", "writing_error", "collided", "arm_collided", "dtw_pos_m", "robot_feasible"):
            if k in s and isinstance(s[k], dict):
                out[k] = s[k].get("mean")
        out["synthesis_time_per_demo_s"] = m.get("synthesis_time_per_demo_s")
        out["num_demos"] = m.get("num_demos")
        rob = m.get("robot") or {}
        out["robot_redrawn"] = (rob.get("redraws") or {}).get("demos_redrawn")
        out["robot_dropped"] = (rob.get("dropped") or {}).get("count")
    zp = d / "dataset.zarr"
    if (zp / "meta").is_dir():
        try:
            import zarr

            z = zarr.open_group(str(zp), mode="r")
            ends = np.asarray(z["meta/episode_ends"][:])
            ee = np.asarray(z["data/lowdim_ee_states"][:], dtype=np.float64)
            act = np.asarray(z["data/action"][:], dtype=np.float64)
            rate = 10.0
            lens = np.diff(np.concatenate([[0], ends]))
            ep = np.repeat(np.arange(len(lens)), lens)  # each sample's episode
            same1, same2 = ep[1:] == ep[:-1], ep[2:] == ep[:-2]  # pairs / triples inside one episode
            a2 = np.abs(np.diff(ee[:, 2], 2)) * rate * rate
            az = np.zeros(len(lens))
            np.maximum.at(az, ep[:-2][same2], a2[same2])
            step = np.bincount(ep, weights=np.linalg.norm(act[:, :3], axis=1), minlength=len(lens)) / lens
            # hesitations: control steps in which the hand moves under 1 cm/s
            slow = (np.linalg.norm(np.diff(ee[:, :3], axis=0), axis=1) * rate < 0.01) & same1
            still = np.bincount(ep[:-1], weights=slow, minlength=len(lens))
            out["peak_vertical_accel_m_s2_median"] = float(np.median(az[lens > 2]))
            out["still_steps_mean"] = float(np.mean(still))
            out["episode_length_steps_mean"] = float(np.mean(lens))
            out["action_step_m_mean"] = float(np.mean(step))
        except Exception as e:  # a diagnostic only: say why it is missing
            out["zarr_error"] = f"{type(e).__name__}: {e}"
    return out


# -- table --------------------------------------------------------------------------------------


def _pct(x: float) -> str:
    return f"{100 * x:.0f}"


def collect(work: Path, tasks, methods) -> dict:
    res: dict = {}
    for t in tasks:
        for m in methods:
            rows = []
            for sd in sorted((work / t / m).glob("seed_*")):
                p = sd / "eval" / "results.json"
                if p.is_file():
                    r = json.loads(p.read_text())
                    r["train_seed"] = int(sd.name.split("_")[1])
                    info = sd / "train.json"
                    r["train"] = json.loads(info.read_text()) if info.is_file() else {}
                    rows.append(r)
            if rows:
                res.setdefault(t, {})[m] = rows
    return res


def build_table(work: Path, tasks, methods, reference: str = "fte") -> tuple[str, dict]:
    """Markdown and JSON of every row under ``work``."""
    res = collect(work, tasks, methods)
    out: dict = {"tasks": {}}
    md = []
    for t, by_m in res.items():
        tj = {}
        md.append(f"\n### {t}\n")
        has_we = any("writing_error" in e for rows in by_m.values() for r in rows for e in r["episodes"])
        head = ["method", "seeds", "success per seed (Wilson 95 %)", "success pooled (Wilson 95 %)"]
        if has_we:
            head += ["writing error (bootstrap 95 %)", "per seed"]
        head += ["EE / arm collision rate (bootstrap 95 %)"]
        if reference in by_m:
            head += [f"vs {reference}: success diff" + (", writing error diff" if has_we else "") +
                     " (paired over instances, 95 %) [over training seeds, Welch 95 %]"]
        head += ["data: task success / valid" + (" / writing error" if has_we else "")]
        md.append("| " + " | ".join(head) + " |")
        md.append("|" + "---|" * len(head))
        for m in methods:
            if m not in by_m:
                continue
            rows = sorted(by_m[m], key=lambda r: r["train_seed"])
            s = summarize(rows)
            pr = {}
            if reference in by_m and m != reference:
                for key in ("success", "writing_error"):
                    pr[key] = paired(rows, sorted(by_m[reference], key=lambda r: r["train_seed"]), key)
            s["paired_vs_" + reference] = pr
            s["data"] = data_stats(work / t, m)
            s["train"] = {"steps": rows[0]["train"].get("steps"), "train_s": [r["train"].get("train_s") for r in rows]}
            s["eval_wall_s"] = [r.get("wall_time_s") for r in rows]
            s["commands"] = [r.get("command") for r in rows]
            tj[m] = s
            per = ", ".join(f"{x['successes']}/{x['episodes']} ({_pct(x['wilson95'][0])}–{_pct(x['wilson95'][1])} %)"
                            for x in s["success_per_seed"])
            sp = s["success_pooled"]
            twin = rows[0].get("same_data_as")
            if twin:
                s["same_data_as"] = twin
            cells = [f"{m} (data identical to {twin}'s: its rows)" if twin else m, str(len(rows)), per,
                     f"{_pct(sp['rate'])} % ({_pct(sp['wilson95'][0])}–{_pct(sp['wilson95'][1])} %)"]
            if has_we:
                w = s.get("writing_error")
                cells += [f"{w['mean']:.3f} ({w['ci95'][0]:.3f}–{w['ci95'][1]:.3f})" if w else "—",
                          ", ".join(f"{v:.3f}" for v in w["per_seed"]) if w else "—"]
            col = []
            for key in ("ee_collided", "arm_collided"):
                c = s.get(key)
                col.append(f"{_pct(c['mean'])} % ({_pct(c['ci95'][0])}–{_pct(c['ci95'][1])})" if c else "—")
            cells.append(" / ".join(col))
            if reference in by_m:
                if m == reference:
                    cells.append("—")
                else:
                    parts = []
                    for key, fmt in (("success", lambda v: f"{100 * v:+.1f} pt"), ("writing_error", lambda v: f"{v:+.3f}")):
                        p = pr.get(key)
                        if p and (key != "writing_error" or has_we):
                            cell = f"{fmt(p['mean_diff'])} ({fmt(p['ci95'][0])} … {fmt(p['ci95'][1])})"
                            if np.isfinite(p["seed_ci95"][0]):
                                cell += f" [seeds: {fmt(p['seed_ci95'][0])} … {fmt(p['seed_ci95'][1])}]"
                            parts.append(cell)
                    cells.append("; ".join(parts) or "—")
            ds = s["data"]
            dcell = " / ".join(_pct(ds[k]) + " %" if ds.get(k) is not None else "—" for k in ("task_success", "valid"))
            if has_we:
                dcell += f" / {ds['writing_error']:.3f}" if ds.get("writing_error") is not None else " / —"
            cells.append(dcell)
            md.append("| " + " | ".join(cells) + " |")
        out["tasks"][t] = tj
        md += diagnostics_md(work, t, by_m, tj, methods)
    return "\n".join(md) + "\n", out


#: Board-yaw bins (deg, absolute) for write-a's per-instance breakdown.
YAW_BINS = ((0, 10), (10, 15), (15, 90))


def diagnostics_md(work: Path, task: str, by_m: dict, tj: dict, methods) -> list:
    """Per task: what each method's data looks like, and (where the task has a board) the
    policies' writing error by the board's yaw on the held-out instances."""
    md = ["", f"Data of each method ({task}; `fte synth` metrics on the {{n}} demos, and the motion at 10 Hz):", "",
          "| method | demos (redrawn / dropped for the robot) | data task success | data valid | data writing error | data EE / arm collided | peak vertical accel. (median, m/s²) | mean step (mm) | steps under 1 cm/s per demo | steps per demo |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    n = None
    for m in methods:
        if m not in tj:
            continue
        d = tj[m]["data"]
        n = d.get("num_demos", n)
        f = lambda k, fmt: fmt.format(d[k]) if d.get(k) is not None else "—"  # noqa: E731
        md.append(f"| {m} | {f('num_demos', '{}')} ({f('robot_redrawn', '{}')} / {f('robot_dropped', '{}')}) | "
                  f"{f('task_success', '{:.0%}')} | {f('valid', '{:.0%}')} | {f('writing_error', '{:.3f}')} | "
                  f"{f('collided', '{:.0%}')} / {f('arm_collided', '{:.0%}')} | "
                  f"{f('peak_vertical_accel_m_s2_median', '{:.2f}')} | "
                  f"{d['action_step_m_mean'] * 1000:.1f} | {f('still_steps_mean', '{:.1f}')} | "
                  f"{f('episode_length_steps_mean', '{:.1f}')} |" if d.get("action_step_m_mean") is not None else f"| {m} | — |")
    md[1] = md[1].replace("{n}", str(n))
    md += failed_checks_md(task, by_m, methods)
    ip = work / task / "instances.json"
    if ip.is_file() and any("writing_error" in e for rows in by_m.values() for r in rows for e in r["episodes"]):
        inst = json.loads(ip.read_text())
        yaw = {int(k): abs(v["board"][3]) for k, v in inst.items() if "board" in v}
        md += ["", f"Policies' writing error by the held-out board's |yaw| ({task}; mean over seeds and instances):", "",
               "| method | " + " | ".join(f"{a}–{b}° (n={sum(a <= y < b for y in yaw.values())})" for a, b in YAW_BINS) + " |",
               "|---|" + "---|" * len(YAW_BINS)]
        for m in methods:
            if m not in by_m:
                continue
            cells = []
            for a_, b_ in YAW_BINS:
                v = [e["writing_error"] for r in by_m[m] for e in r["episodes"]
                     if "writing_error" in e and a_ <= yaw.get(e["instance_index"], -1) < b_]
                cells.append(f"{np.mean(v):.3f}" if v else "—")
            md.append(f"| {m} | " + " | ".join(cells) + " |")
    return md


def failed_checks(rows: list) -> dict:
    """Per success predicate (``moved:box:@push`` ...), in how many of the rows' episodes it
    failed; ``None``: the episodes that failed none (successes)."""
    out: dict = {}
    for r in rows:
        for e in r["episodes"]:
            bad = [k for k, v in (e.get("predicates") or {}).items() if not v]
            for k in bad or [None]:
                out[k] = out.get(k, 0) + 1
    return out


def failed_checks_md(task: str, by_m: dict, methods) -> list:
    """Where the policies fail: per method, the episodes each success check failed in (a task
    with one check, write-a's, says nothing more than the success column and is left out)."""
    per = {m: failed_checks(by_m[m]) for m in methods if m in by_m}
    names = sorted({k for m in per for r in by_m[m] for e in r["episodes"] for k in (e.get("predicates") or {})})
    if len(names) < 2:
        return []
    md = ["", f"Which success check the policies' episodes fail ({task}; episodes over seeds x instances, an "
              "episode can fail several):", "",
          "| method | episodes | " + " | ".join(f"`{k}` failed" for k in names) + " |", "|---|---|" + "---|" * len(names)]
    for m, d in per.items():
        n = sum(len(r["episodes"]) for r in by_m[m])
        md.append(f"| {m} | {n} | " + " | ".join(str(d.get(k, 0)) for k in names) + " |")
    return md


def copy_row(a, task: str, src: str, dst: str, seed: int) -> None:
    """``dst``'s data is byte-identical to ``src``'s: training (same seed, one thread, CPU) and
    evaluation are deterministic, so ``src``'s row is ``dst``'s; copied, marked ``same_data_as``."""
    s_dir, d_dir = a.work / task / src / f"seed_{seed}", a.work / task / dst / f"seed_{seed}"
    p = d_dir / "eval" / "results.json"
    if p.is_file() or not (s_dir / "eval" / "results.json").is_file():
        return
    _log(f"{task} {dst} seed {seed}: data identical to {src}'s, its row copied")
    r = json.loads((s_dir / "eval" / "results.json").read_text())
    r["same_data_as"] = src
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(r, indent=1))
    (d_dir / "train.json").write_text((s_dir / "train.json").read_text())


def check_cli(a, task: str, method: str, seed: int) -> None:
    """Run one row's ``fte policy-eval`` command and compare its episodes with the benchmark's."""
    ckpt = a.work / task / method / f"seed_{seed}"
    ours = json.loads((ckpt / "eval" / "results.json").read_text())
    out = a.work / "cli_check" / f"{task}_{method}_{seed}"
    cmd = policy_eval_cmd(a, task, ckpt, out)
    cmd = [sys.executable, "-m", "fte.cli", *cmd[1:]]
    _run(cmd, a.work / "cli_check.log")
    cli = json.loads((out / "results.json").read_text())
    diffs = [(x["instance_index"], x.get("writing_error"), y.get("writing_error"), x["success"], y["success"])
             for x, y in zip(ours["episodes"], cli["episodes"])
             if x["success"] != y["success"] or abs(x.get("writing_error", 0) - y.get("writing_error", 0)) > 1e-9]
    _log(f"cli check {task} {method} seed {seed}: {len(ours['episodes'])} episodes, {len(diffs)} differ {diffs[:5]}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="training seeds")
    p.add_argument("--num-demos", type=int, default=256)
    p.add_argument("--data-seed", type=int, default=0, help="fte synth --seed, the same for every method")
    p.add_argument("--steps", type=int, default=10000, help="gradient steps per policy")
    p.add_argument("--batch-size", type=int, default=100)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="BC-MLP layer widths")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (robomimic's default 1e-4 is "
                   "for runs 10-100x longer)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--python", type=Path, default=Path("/tmp/rm-venv/bin/python"),
                   help="the venv with benchmarks/requirements-policy.txt")
    p.add_argument("--obs", choices=("lowdim", "image"), default="lowdim",
                   help="the policy's inputs: every low-dimensional key (object poses included), or camera "
                   "images + the robot's own state (--cameras at --image-size; rendered data and evaluation)")
    p.add_argument("--cameras", nargs="+", default=["front"], help="--obs image: the example's cameras to use")
    p.add_argument("--image-size", nargs=2, type=int, default=[96, 128], metavar=("H", "W"),
                   help="--obs image: rendered size of each camera")
    p.add_argument("--encoder", choices=("shallow", "resnet18"), default="shallow",
                   help="--obs image: the image encoder per camera (shallow: CPU-sized; resnet18: robomimic's "
                   "default, for a GPU)")
    p.add_argument("--cuda", action="store_true", help="train on the GPU (the venv's torch must have CUDA)")
    p.add_argument("--work", type=Path, default=None, help="default /tmp/bench_policy (--obs image: "
                   "/tmp/bench_policy_image)")
    p.add_argument("--table", type=Path, default=None, help="default benchmarks/results/policy_table.md "
                   "(--obs image: policy_table_image.md)")
    p.add_argument("--reference", default="fte", choices=METHODS)
    p.add_argument("--table-only", action="store_true")
    p.add_argument("--check-cli", nargs=3, metavar=("TASK", "METHOD", "SEED"),
                   help="re-run one row with the fte policy-eval command and compare")
    a = p.parse_args(argv)
    sfx = "_image" if a.obs == "image" else ""
    a.work = (a.work or Path(f"/tmp/bench_policy{sfx}")).resolve()
    a.table = a.table or ROOT / "benchmarks" / "results" / f"policy_table{sfx}.md"
    if a.check_cli:
        check_cli(a, a.check_cli[0], a.check_cli[1], int(a.check_cli[2]))
        return 0
    if not a.table_only:
        from fte.env import make_env

        for t in a.tasks:
            h5 = {m: prepare_data(a, t, m) for m in a.methods}
            env = make_env(task_arg(a, t), render=a.obs == "image")
            dump_instances(env, a.episodes, a.work / t / "instances.json")
            twin = {m: same_data_as(a, t, m, list(a.methods)) for m in a.methods}
            for s in a.seeds:
                for m in a.methods:
                    if twin[m] is not None:  # identical data, same seed: the same policy and episodes
                        copy_row(a, t, twin[m], m, s)
                        continue
                    ckpt = train(a, t, m, h5[m], s)
                    evaluate(a, env, t, ckpt)
                    write_table(a)
    write_table(a)
    return 0


def plot_table(js: dict, path: Path) -> None:
    """One panel per task and metric: each method's mean with its interval and its seeds' values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = []
    for t, tj in js["tasks"].items():
        panels.append((t, "success", "success rate"))
        if any("writing_error" in v for v in tj.values()):
            panels.append((t, "writing_error", "writing error"))
    if not panels:
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.2), squeeze=False)
    for ax, (t, key, label) in zip(axes[0], panels):
        ms = [m for m in METHODS if m in js["tasks"][t]]
        for i, m in enumerate(ms):
            s = js["tasks"][t][m]
            if key == "success":
                sp = s["success_pooled"]
                mean, (lo, hi) = sp["rate"], sp["wilson95"]
                seeds = [x["rate"] for x in s["success_per_seed"]]
            else:
                mean, (lo, hi), seeds = s[key]["mean"], s[key]["ci95"], s[key]["per_seed"]
            ax.bar(i, mean, color="tab:blue" if m.startswith("fte") else "tab:gray", alpha=0.7)
            ax.errorbar(i, mean, yerr=[[mean - lo], [hi - mean]], color="k", capsize=4)
            ax.plot([i] * len(seeds), seeds, "o", color="k", ms=3)
        ax.set_xticks(range(len(ms)), ms, rotation=30)
        if key == "success":
            ax.set_ylim(0, 1)  # all-zero rows must not stretch the axis
        ax.set_title(f"{t}: {label}" + (" (higher is better)" if key == "success" else " (lower is better)"),
                     fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_table(a) -> None:
    md, js = build_table(a.work, TASKS, METHODS, a.reference)
    js["settings"] = {"num_demos": a.num_demos, "data_seed": a.data_seed, "steps": a.steps, "batch_size": a.batch_size,
                      "hidden": a.hidden, "lr": a.lr, "episodes": a.episodes, "python": str(a.python),
                      "obs": a.obs, "policy": "robomimic BC-MLP, n_obs_steps 2, n_action_steps 8 (absolute targets -> "
                      "delta actions), control-step input" + (f"; images {a.cameras} at {a.image_size[0]}x{a.image_size[1]}, "
                      "current frame, ShallowConv + spatial softmax per camera; proprioception only" if a.obs == "image" else "")}
    a.table.parent.mkdir(parents=True, exist_ok=True)
    steps = {t: sorted({s["train"]["steps"] for s in tj.values()}) for t, tj in js["tasks"].items()}
    inputs = (f"cameras {' + '.join(a.cameras)} at {a.image_size[0]}x{a.image_size[1]} + robot state, no object poses; "
              if a.obs == "image" else "")
    head = (f"Policy-level comparison (benchmarks/bench_policy.py --obs {a.obs}): robomimic BC-MLP {a.hidden} ({inputs}2 "
            f"frames in, 8 targets out), {a.num_demos} demos per method (data seed {a.data_seed}), {a.episodes} held-out instances per "
            "policy; gradient steps: " + ", ".join(f"{t} {'/'.join(map(str, v))}" for t, v in steps.items()) + ".\n")
    js["settings"]["steps_per_task"] = steps
    a.table.write_text(head + md)
    a.table.with_suffix(".json").write_text(json.dumps(js, indent=1))
    plot_table(js, a.table.with_suffix(".png"))


if __name__ == "__main__":
    sys.exit(main())
