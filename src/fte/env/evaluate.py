"""``fte policy-eval``: a policy's closed-loop success on a task's held-out instances.

:func:`run_policy_eval` rolls the policy out on ``episodes`` instances (``seed`` .. ``seed +
episodes - 1`` of the environment's held-out instance stream), and writes into ``out``:

- ``results.json``: per episode (instance, success, each predicate, validity, writing error,
  collisions of the end effector and of the arm with the scene's density field, IK and speed
  clips, steps, wall time) and the summary (success rate with its Wilson 95 % interval, the
  metrics' means and rates, seconds per step);
- ``videos/episode_<k>.mp4``: the cameras side by side, per episode (when rendering);
- ``report.html``: one offline page with the summary, the episodes and their videos.

The folder follows fte's rule for outputs (:mod:`fte.runs.folder`: locked while written, staged,
published together, only fte's own files replaced).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..errors import FteError

__all__ = ["wilson_interval", "run_policy_eval", "evaluate_policy", "OUTPUT_NAMES"]

#: What a policy-eval run writes into its folder.
OUTPUT_NAMES = ("results.json", "report.html", "videos")


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default): ``(low, high)``.

    ``(0, 1)`` for ``n = 0``.
    """
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if successes <= 0 else max(0.0, c - h)  # exact at the ends (no rounding residue)
    hi = 1.0 if successes >= n else min(1.0, c + h)
    return float(lo), float(hi)


def _episode_record(k: int, idx: int, r: dict, wall: float) -> dict:
    info = r["info"]
    rec = {"episode": k, "instance_seed": int(info["instance_seed"]), "instance_index": int(idx),
           "success": bool(info["success"]), "predicates": info.get("predicates", {}),
           "valid": bool(info.get("valid", True)), "invalid_reasons": info.get("invalid_reasons", []),
           "steps": int(r["steps"]), "ik_clips": int(info["ik_clips"]), "speed_clips": int(info["speed_clips"]),
           "wall_s": wall, "policy_s": r["policy_s"], "env_s": r["env_s"]}
    for key in ("writing_error", "ee_collided", "ee_min_clearance", "arm_collided", "arm_min_clearance"):
        if key in info:
            rec[key] = info[key]
    return rec


def _summary(eps: list[dict]) -> dict:
    n = len(eps)
    s = sum(e["success"] for e in eps)
    lo, hi = wilson_interval(s, n)
    out = {"episodes": n, "successes": int(s), "success_rate": s / n if n else 0.0, "success_ci95": [lo, hi],
           "valid_rate": float(np.mean([e["valid"] for e in eps])) if n else 0.0,
           "ik_clips_per_episode": float(np.mean([e["ik_clips"] for e in eps])) if n else 0.0,
           "speed_clips_per_episode": float(np.mean([e["speed_clips"] for e in eps])) if n else 0.0,
           "steps_per_episode": float(np.mean([e["steps"] for e in eps])) if n else 0.0}
    steps = sum(e["steps"] for e in eps)
    if steps:
        out["env_s_per_step"] = sum(e["env_s"] for e in eps) / steps
        out["policy_s_per_step"] = sum(e["policy_s"] for e in eps) / steps
        out["wall_s_per_step"] = sum(e["wall_s"] for e in eps) / steps
    preds = sorted({k for e in eps for k in e["predicates"]})
    out["predicates"] = {k: float(np.mean([e["predicates"].get(k, False) for e in eps])) for k in preds}
    for key, name in (("ee_collided", "ee_collision_rate"), ("arm_collided", "arm_collision_rate")):
        v = [e[key] for e in eps if key in e]
        if v:
            out[name] = float(np.mean(v))
    w = [e["writing_error"] for e in eps if "writing_error" in e]
    if w:
        out["writing_error"] = {"mean": float(np.mean(w)), "median": float(np.median(w)), "max": float(np.max(w))}
    return out


def evaluate_policy(env, policy, episodes: int, seed: int = 0, *, n_obs_steps: int | None = None,
                    n_action_steps: int | None = None, video_dir: Path | None = None, reporter=None) -> dict:
    """Roll ``policy`` out on instances ``seed .. seed + episodes - 1`` of ``env``.

    Returns
    -------
    dict with ``episodes`` (list of per-episode records) and ``summary`` (see the module docstring)
    """
    from .policies import rollout

    if int(episodes) < 1:
        raise FteError(f"episodes must be >= 1, got {episodes}")
    e = env.unwrapped
    e.instances.prefetch(e.instance_seed, range(seed, seed + int(episodes)))  # one batched synthesis
    bar = reporter.bar(int(episodes), "episodes") if reporter is not None else None
    eps = []
    for k in range(int(episodes)):
        idx = seed + k
        frames: list = []
        grab = None
        if video_dir is not None:
            def grab(obs, info, frames=frames):
                frames.append(e.camera_frame())  # RGB, whatever order the observations store
        t0 = time.perf_counter()
        r = rollout(e, policy, seed=idx, n_obs_steps=n_obs_steps, n_action_steps=n_action_steps, on_step=grab)
        rec = _episode_record(k, idx, r, time.perf_counter() - t0)
        if video_dir is not None and frames:
            from ..report import preview_mp4

            video_dir.mkdir(parents=True, exist_ok=True)
            name = f"episode_{k:03d}.mp4"
            (video_dir / name).write_bytes(preview_mp4(frames, e.rate_hz))
            rec["video"] = f"videos/{name}"
        eps.append(rec)
        if bar is not None:
            done = sum(x["success"] for x in eps)
            bar.set_postfix_str(f"success {done}/{len(eps)}", refresh=False)
            bar.update(1)
    if bar is not None:
        bar.close()
    return {"episodes": eps, "summary": _summary(eps)}


def _report_html(res: dict) -> str:
    from ..report import _esc, _fmt, _page, _pct, _table

    s = res["summary"]
    lo, hi = s["success_ci95"]
    rows = [["task", _esc(res["task"])], ["policy", _esc(res["policy"])],
            ["episodes (instances)", f"{s['episodes']} (seed {res['instance_seed']}, indices {res['seeds'][0]}.."
                                     f"{res['seeds'][-1]})"],
            ["success", f"{_pct(s['success_rate'])} ({s['successes']}/{s['episodes']}; Wilson 95 %: "
                        f"{_pct(lo)} – {_pct(hi)})"],
            ["valid", _pct(s["valid_rate"])]]
    rows += [[f"predicate {_esc(k)}", _pct(v)] for k, v in s["predicates"].items()]
    for key in ("ee_collision_rate", "arm_collision_rate"):
        if key in s:
            rows.append([key.replace("_", " "), _pct(s[key])])
    if "writing_error" in s:
        rows.append(["writing error (mean / max)", f"{_fmt(s['writing_error']['mean'])} / {_fmt(s['writing_error']['max'])}"])
    rows += [["IK clips per episode", _fmt(s["ik_clips_per_episode"])],
             ["steps per episode", _fmt(s["steps_per_episode"])],
             ["seconds per step (env / policy)", f"{_fmt(s.get('env_s_per_step'))} / {_fmt(s.get('policy_s_per_step'))}"],
             ["rendering", "yes" if res["render"] else "no"],
             ["n_obs_steps / n_action_steps", f"{res['n_obs_steps']} / {res['n_action_steps']}"]]
    head = ["episode", "instance", "success", "valid", "steps", "IK clips", "writing error", "ee collided",
            "arm collided", "video"]
    ep_rows = []
    for e in res["episodes"]:
        vid = f'<video controls muted width="480" src="{_esc(e["video"])}"></video>' if "video" in e else "—"
        ep_rows.append([e["episode"], e["instance_index"], _fmt(e["success"]), _fmt(e["valid"]), e["steps"],
                        e["ik_clips"], _fmt(e.get("writing_error")), _fmt(e.get("ee_collided")),
                        _fmt(e.get("arm_collided")), vid])
    return _page(f"policy-eval: {res['task']}", [("summary", "Summary", _table(["", ""], rows)),
                                                 ("episodes", "Episodes", _table(head, ep_rows))])


def run_policy_eval(task, policy: str, out, *, episodes: int = 50, seed: int = 0, render: bool | None = None,
                    videos: bool | None = None, n_obs_steps: int | None = None, n_action_steps: int | None = None,
                    policy_kwargs: dict | None = None, instance_seed: int | None = None, max_steps: int | None = None,
                    overwrite: bool = False, quiet: bool = False, policy_python=None) -> dict:
    """What ``fte policy-eval`` does: build the task's environment, load ``policy`` (a SPEC, see
    :func:`fte.env.policies.load_policy`), evaluate it on ``episodes`` held-out instances and
    write results.json, videos/ and report.html into ``out``.

    Parameters
    ----------
    task : TaskConfig, task.yaml or an example's name
    policy : str
        ``module:callable``, a LeRobot policy folder or a Diffusion Policy checkpoint.
    out : path of the output folder
    episodes, seed : the instances ``seed .. seed + episodes - 1``
    render : bool, optional
        Camera images in the observations (default: the task's ``render.enabled``).
    videos : bool, optional
        Write a video per episode (default: when rendering; without rendering the cameras are
        rendered for the videos only).
    n_obs_steps, n_action_steps : override the policy's
    policy_kwargs : keyword arguments of a policy class
    policy_python : path, optional
        Run the policy in this interpreter (:class:`fte.env.remote.RemotePolicy`).
    instance_seed, max_steps : as :class:`fte.env.TaskEnv`

    Returns
    -------
    dict: what results.json holds
    """
    from ..progress import Reporter
    from ..runs.folder import OutputFolder, Staging
    from .env import TaskEnv
    from .instances import load_task
    from .policies import DEFAULT_N_ACTION_STEPS, DEFAULT_N_OBS_STEPS, load_policy

    rep = Reporter(quiet)
    cfg = load_task(task)
    with OutputFolder(out, overwrite=overwrite, command="policy-eval") as folder:
        folder.check(list(OUTPUT_NAMES))
        st = Staging(folder)
        pol = None
        try:
            with rep.stage(f"preparing the {cfg.name} environment"):
                do_render = bool(cfg.render.enabled if render is None else render)
                want_videos = do_render if videos is None else bool(videos)
                env = TaskEnv(cfg, render=render, instance_seed=instance_seed, max_steps=max_steps,
                              render_mode="rgb_array" if want_videos and not do_render else None, quiet=quiet)
                pol = load_policy(policy, env, policy_kwargs, python=policy_python)
            no = int(n_obs_steps or getattr(pol, "n_obs_steps", None) or DEFAULT_N_OBS_STEPS)
            na = int(n_action_steps or getattr(pol, "n_action_steps", None) or DEFAULT_N_ACTION_STEPS)
            t0 = time.perf_counter()
            ev = evaluate_policy(env, pol, episodes, seed, n_obs_steps=no, n_action_steps=na,
                                 video_dir=st.dir / "videos" if want_videos and env.renderer is not None else None,
                                 reporter=rep)
            res = {"task": cfg.name, "policy": policy, "policy_kwargs": policy_kwargs or {},
                   "policy_python": None if policy_python is None else str(policy_python),
                   "instance_seed": env.instance_seed, "seeds": list(range(seed, seed + int(episodes))),
                   "render": env.rendering, "n_obs_steps": no, "n_action_steps": na,
                   "rate_hz": env.rate_hz, "max_steps": env.max_steps, "wall_time_s": time.perf_counter() - t0,
                   "summary": ev["summary"], "episodes": ev["episodes"]}
            st.temp_path("results.json").write_text(json.dumps(res, indent=1))
            st.temp_path("report.html").write_text(_report_html(res), encoding="utf-8")
            st.publish(cfg.name)
        except BaseException:
            st.abort()
            raise
        finally:
            if callable(getattr(pol, "close", None)):
                pol.close()  # a worker process
    s = res["summary"]
    lo, hi = s["success_ci95"]
    rep.info(f"{cfg.name}: success {s['successes']}/{s['episodes']} = {s['success_rate']:.1%} "
             f"(Wilson 95 %: {lo:.1%} - {hi:.1%}); wrote {Path(out) / 'results.json'}")
    return res
