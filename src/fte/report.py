"""report.html: one self-contained page of a run (``fte synth`` or ``fte bench``) that opens offline.

The page is built from what the run wrote (metrics.json or bench.json, plots/, demos.h5 and, when
rendered, the dataset images), so it can also be rebuilt later: :func:`write_synth_report`,
:func:`write_bench_report`. Images are embedded as base64 PNG and the preview as a base64 H.264
MP4, so the one file can be mailed or opened from anywhere without a server or network.

A synth report holds: the run summary (task, method, seed, fte version, counts, timings, the
gripper's and the arm's collision rates, the share of demos for which each per-demo yes/no metric
holds, and the outputs the folder really holds), the robot stage (IK, feasibility and arm
collisions before and after the rejection, the shares rejected by reason, redraws, demos left
out: metrics.json's ``robot``), the avoidance comparison (``--compare-oa``: the gripper's and the
arm's collision rates with and without avoidance), the metrics table with the expert as the
reference (the expert measured against itself: DTW, goal and writing error 0; its own clearance
when the task has a scene), the overlay plots, the per-demo histograms, the worst demos by DTW
and by clearance (the arm's clearance where the run has a robot; keys in demos.h5, their yes/no
metrics, and their paths drawn against the expert), per-camera contact sheets and an MP4 preview
of a few rendered demos.

Per-demo metrics are shown generically: any per-demo value that is a bool (``task_success``,
``valid``, a physics twin's verdict, also one level down in a per-demo dict as ``name.key``) gets
a share in the summary and a column in the worst-demos tables; strings and lists of strings (the
reasons a demo is invalid) a text column; numbers a row of the metrics table. A bench report holds the method comparison (table, bar chart, paths of every method).
A small script marks ``<body data-images=... data-video=...>`` once the page has loaded, which
the browser test reads.
"""

from __future__ import annotations

import base64
import html
import io
import json
import time
from pathlib import Path

import numpy as np

from .errors import FteError
from .io.atomic import atomic_path

__all__ = ["write_synth_report", "write_bench_report", "preview_mp4"]


def _version() -> str:
    # The package root sits above this layer; the installed distribution says the same.
    try:
        from importlib.metadata import version

        return version("follow-the-expert")
    except Exception:  # noqa: BLE001 (run from a source tree without installing)
        return "unknown"

_CSS = """
body{font:14px/1.45 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1180px;padding:16px 24px;color:#1b1f24}
h1{font-size:22px;margin:8px 0 4px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid #d0d7de;padding-bottom:4px}
table{border-collapse:collapse;margin:6px 0}td,th{border:1px solid #d0d7de;padding:3px 8px;text-align:right}
th{background:#f6f8fa}td:first-child,th:first-child{text-align:left}.muted{color:#57606a}
img{max-width:100%;border:1px solid #eaeef2;margin:4px 0}.grid{display:grid;grid-template-columns:1fr 1fr;gap:8px}
video{max-width:100%;background:#000}code{background:#f6f8fa;padding:1px 4px}
"""

_CHECK = """<script>
(function(){
  var b=document.body;
  function mark(){var im=[].slice.call(document.images);
    b.dataset.images=im.filter(function(i){return i.complete&&i.naturalWidth>0;}).length+'/'+im.length;}
  window.addEventListener('load',mark);
  var v=document.querySelector('video');
  if(!v){b.dataset.video='none';return;}
  b.dataset.video='loading';
  v.addEventListener('loadedmetadata',function(){b.dataset.video='ok';});
  v.addEventListener('error',function(){b.dataset.video='error';});
})();
</script>"""

# metric key -> (label, scale to the shown unit)
_METRICS = {
    "dtw_pos_m": ("DTW position [mm]", 1e3),
    "dtw_ori_rad": ("DTW orientation [deg]", float(np.degrees(1.0))),
    "goal_err_pos_m": ("goal error, worst segment [mm]", 1e3),
    "goal_err_ori_rad": ("goal error orientation [deg]", float(np.degrees(1.0))),
    "writing_error": ("writing error", 1.0),
    "collided": ("gripper collided [share]", 1.0),
    "min_clearance": ("gripper min clearance (rho_th - rho)", 1.0),
    "arm_collided": ("arm collided [share]", 1.0),
    "arm_min_clearance": ("arm min clearance (rho_th - rho)", 1.0),
    "robot_feasible": ("robot can run it [share]", 1.0),
    "max_joint_speed_ratio": ("max joint speed / limit", 1.0),
    "task_success": ("task success [share]", 1.0),
    "valid": ("physically valid [share]", 1.0),
    "twin_success": ("task success in the physics twin [share]", 1.0),
    "twin_gap_m": ("twin: objects' final gap to the kinematic poses [mm]", 1e3),
}
# clearances: the smaller the worse (the bench shows their minimum)
_CLEARANCES = ("min_clearance", "arm_min_clearance")
# the stage's shares of demos by reason (fte.robot.feasibility.REASONS and the arm's collisions)
_REASONS = {"ik_failed": "IK failed", "joint_limit": "joint limit", "velocity": "joint velocity",
            "acceleration": "joint acceleration", "arm_collision": "arm collision"}


def _esc(x) -> str:
    return html.escape(str(x))


def _png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _img(path: Path, alt: str) -> str:
    return f'<img alt="{_esc(alt)}" src="{_png_uri(Path(path).read_bytes())}">'


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    v = float(v)
    return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}"


def _table(header: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{_esc(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _page(title: str, sections: list[tuple[str, str, str]]) -> str:
    nav = " · ".join(f'<a href="#{sid}">{_esc(name)}</a>' for sid, name, _ in sections)
    body = "".join(f'<section id="{sid}"><h2>{_esc(name)}</h2>{content}</section>' for sid, name, content in sections)
    return (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{_esc(title)}</title>"
            f"<style>{_CSS}</style></head><body><h1>{_esc(title)}</h1><p class=\"muted\">{nav}</p>{body}"
            f"<p class=\"muted\">written by fte {_version()} on {time.strftime('%Y-%m-%d %H:%M')}</p>"
            f"{_CHECK}</body></html>")


def _write(out: Path, page: str) -> Path:
    dst = out / "report.html"
    with atomic_path(dst) as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
    return dst


def _pct(x) -> str:
    return "—" if x is None else f"{float(x):.1%}"


def _flat_row(r: dict) -> dict:
    """A per-demo row with dict values flattened one level (``{"physics": {"ok": True}}`` ->
    ``physics.ok``), as the report shows nested per-demo results."""
    out = {}
    for k, v in r.items():
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            out[k] = v
    return out


def _per_demo(m: dict) -> list[dict]:
    return [_flat_row(r) for r in m.get("per_demo", [])]


def _is_text(v) -> bool:
    return isinstance(v, str) or (isinstance(v, list) and all(isinstance(x, str) for x in v))


def _flag_keys(rows: list[dict]) -> list[str]:
    """Per-demo keys whose every present value is a bool (in first-seen order), bar the collision
    flags, which have rates of their own in the summary."""
    keys: dict[str, bool] = {}
    for r in rows:
        for k, v in r.items():
            keys[k] = keys.get(k, True) and isinstance(v, bool)
    return [k for k, ok in keys.items() if ok and k not in ("collided", "arm_collided")]


def _text_keys(rows: list[dict]) -> list[str]:
    keys: dict[str, bool] = {}
    for r in rows:
        for k, v in r.items():
            if k != "key":
                keys[k] = keys.get(k, True) and (v is None or _is_text(v))
    return [k for k, ok in keys.items() if ok and any(r.get(k) for r in rows)]


def _label(k: str) -> str:
    return _METRICS.get(k, (k, 1.0))[0]


def _text(v) -> str:
    if v is None:
        return "—"
    return _esc("; ".join(v) if isinstance(v, list) else v)


def _outputs(out: Path, m: dict) -> list[str]:
    """What the run folder really holds, of what a run writes (a missing one is not listed)."""
    o = m.get("outputs", {})
    names = [Path(o[k]).name for k in ("demos_h5", "dp_zarr", "lerobot") if k in o and (out / Path(o[k]).name).exists()]
    names.append("metrics.json")
    plots = out / "plots"
    if plots.is_dir() and any(plots.iterdir()):
        names.append("plots/")
    names.append("report.html")
    return names


def _summary_rows(m: dict, out: Path) -> list[list]:
    o = m.get("outputs", {})
    rows = [["task", _esc(m.get("task", ""))], ["method", _esc(m.get("method", ""))], ["seed", _esc(m.get("seed"))],
            ["fte version", _version()], ["demos", _esc(m.get("num_demos"))],
            ["segments", _esc(m.get("num_segments"))], ["expert", f"<code>{_esc(m.get('expert', ''))}</code>"],
            ["synthesis wall time", f"{m.get('synthesis_wall_time_s', 0):.3f} s "
                                    f"({m.get('synthesis_time_per_demo_s', 0) * 1e3:.3f} ms per demo)"],
            ["total wall time", f"{m.get('total_wall_time_s') or 0:.1f} s"]]
    if "collision_rate" in m:
        rows.append(["gripper collision rate", f"{m['collision_rate']:.1%} (obstacle avoidance "
                                               f"{'on' if m.get('obstacle_avoidance') else 'off'}, "
                                               f"rho_th {m.get('rho_th')})"])
    after = m.get("robot", {}).get("after_rejection", {})
    if "arm_collision_rate" in after:
        rows.append(["arm collision rate", f"{after['arm_collision_rate']:.1%} of the demos written "
                                           f"(smallest arm clearance {_fmt(after.get('arm_min_clearance'))})"])
    per = _per_demo(m)
    for k in _flag_keys(per):
        vals = [r[k] for r in per if k in r]
        rows.append([_esc(_label(k).removesuffix(" [share]")), f"{sum(vals)} of {len(vals)} demos ({sum(vals) / max(len(vals), 1):.1%})"])
    if o.get("cameras"):
        rows.append(["cameras", _esc(", ".join(o["cameras"])) + f" at {o.get('rate_hz')} Hz"
                     + (f", images {_esc(o['channel_order'].upper())} in dataset.zarr / demos.h5"
                        if o.get("channel_order") else "")])
    if o.get("conventions"):
        rows.append(["files store", _esc(o["conventions"].get("text", ""))])
    rows.append(["outputs", _esc(", ".join(_outputs(out, m)))])
    return rows


def _robot_section(m: dict) -> str | None:
    """metrics.json's ``robot``: the stage before and after its rejection, redraws, demos left out."""
    r = m.get("robot")
    if not r:
        return None
    a, b = r.get("before_rejection", {}), r.get("after_rejection", {})
    head = [["robot", f"<code>{_esc(Path(str(r.get('urdf', ''))).name)}</code> "
                      f"({_esc(', '.join(r.get('joint_names', [])))})"]]
    base = r.get("base")
    if base:
        head.append(["base in the task frame", f"pos {_esc([round(x, 4) for x in base.get('pos', [])])} m, "
                                                f"quat xyzw {_esc([round(x, 4) for x in base.get('quat_xyzw', [])])}"])
    if "ik_start" in r:
        head.append(["start configuration", _esc(r["ik_start"])])
    e = r.get("expert_ik")
    if e:
        head.append(["the expert's IK", f"{e.get('samples')} samples, worst error {_fmt(e['max_pos_err_m'] * 1e3)} mm, "
                                        f"{_fmt(e['max_rot_err_deg'])} deg"])
    rules = [w for w, on in (("infeasible demos", r.get("reject_infeasible")),
                             ("arm collisions", r.get("reject_arm_collisions"))) if on]
    head.append(["rejected and redrawn", _esc(", ".join(rules) or "nothing (kept as drawn)")
                 + f" (at most {_esc(r.get('max_redraws'))} redraws a demo, arm margin "
                   f"{_fmt((r.get('collision_margin_m') or 0) * 1e3)} mm)"])
    rd, dr = r.get("redraws", {}), r.get("dropped", {})
    head.append(["redraws", f"{rd.get('total', 0)} in all, {rd.get('demos_redrawn', 0)} demos redrawn, "
                            f"at most {rd.get('max_per_demo', 0)} for one demo"])
    left = dr.get("indices") or []
    head.append(["left out", f"{dr.get('count', 0)} demos" + (f" (drawn indices {_esc(left)})" if left else "")])
    if "wall_time_s" in r:
        head.append(["stage wall time", f"{r['wall_time_s']:.1f} s"])
    rows = []

    def row(label, key, f=_pct):
        if key in a or key in b:
            rows.append([_esc(label), f(a.get(key)), f(b.get(key))])

    row("demos", "num_demos", lambda v: _esc("—" if v is None else v))
    row("samples IK solved", "ik_success_samples")
    row("demos the robot can run", "feasible_share")
    row("demos rejected", "rejected_share")
    ra, rb = a.get("infeasible_share_by_reason", {}), b.get("infeasible_share_by_reason", {})
    for k in dict.fromkeys([*ra, *rb]):
        rows.append([f"&nbsp;&nbsp;by {_esc(_REASONS.get(k, k))}", _pct(ra.get(k)), _pct(rb.get(k))])
    row("largest joint speed / limit", "max_joint_speed_ratio", _fmt)
    row("largest IK position error (demos kept) [mm]", "accepted_max_pos_err_m",
        lambda v: _fmt(None if v is None else v * 1e3))
    row("largest IK orientation error (demos kept) [deg]", "accepted_max_rot_err_deg", _fmt)
    row("arm collision rate", "arm_collision_rate")
    row("smallest arm clearance (rho_th - rho)", "arm_min_clearance", _fmt)
    row("gripper collision rate", "ee_collision_rate")
    row("smallest gripper clearance (rho_th - rho)", "ee_min_clearance", _fmt)
    row("links that collided (demos)", "arm_collision_links",
        lambda v: _esc(", ".join(f"{k} {n}" for k, n in (v or {}).items()) or "none"))
    return (_table(["", ""], head) + "<h3>Before and after the rejection</h3>"
            + _table(["", "as drawn", "as written"], rows))


def _task_section(m: dict) -> str | None:
    """metrics.json's ``task_check``: the success predicates and validity at the first draw and as
    written, redraws, demos left out, and the physics twin's replay."""
    t = m.get("task_check")
    if not t:
        return None
    if "per_shard" in t:  # a sharded run: the shards' stages, summed where they add up
        parts = t["per_shard"]
        n = sum(p["first_draw"]["num_demos"] for p in parts) or 1

        def mean(key, sub):
            return sum(p[key][sub] * p[key]["num_demos"] for p in parts) / n
        first = {k: mean("first_draw", k) for k in ("task_success", "valid")}
        after = {k: mean("after_redraws", k) for k in ("task_success", "valid")}
        head = [["shards", str(len(parts))],
                ["redraws", str(sum(p["redraws"]["total"] for p in parts))],
                ["left out", f"{sum(p['dropped']['count'] for p in parts)} demos"]]
        rows = [["task success", _pct(first["task_success"]), _pct(after["task_success"])],
                ["physically valid", _pct(first["valid"]), _pct(after["valid"])]]
        return _table(["", ""], head) + _table(["", "first draw", "as written"], rows)
    a, b = t.get("first_draw", {}), t.get("after_redraws", {})
    head = [["success predicates", _esc(", ".join(t.get("predicates", [])) or "none declared")],
            ["redrawn", "demos that fail" if t.get("reject_failed") else "nothing (kept as drawn, flagged)"],
            ["redraws", f"{t.get('redraws', {}).get('total', 0)} in all, "
                        f"{t.get('redraws', {}).get('demos_redrawn', 0)} demos redrawn"],
            ["left out", f"{t.get('dropped', {}).get('count', 0)} demos"]]
    rows = [["task success", _pct(a.get("task_success")), _pct(b.get("task_success"))]]
    for k in dict.fromkeys([*a.get("predicates", {}), *b.get("predicates", {})]):
        rows.append([f"&nbsp;&nbsp;{_esc(k)}", _pct(a.get("predicates", {}).get(k)),
                     _pct(b.get("predicates", {}).get(k))])
    rows.append(["physically valid", _pct(a.get("valid")), _pct(b.get("valid"))])
    for k in dict.fromkeys([*a.get("invalid_by_reason", {}), *b.get("invalid_by_reason", {})]):
        rows.append([f"&nbsp;&nbsp;invalid: {_esc(k.replace('_', ' '))}", _pct(a.get("invalid_by_reason", {}).get(k)),
                     _pct(b.get("invalid_by_reason", {}).get(k))])
    html = _table(["", ""], head) + _table(["", "first draw", "as written"], rows)
    tw = t.get("twin")
    if tw:
        if not tw.get("ran"):
            html += f"<p class=\"muted\">Physics twin skipped: {_esc(tw.get('skipped', ''))}</p>"
        else:
            g = tw.get("final_gap_m", {})
            trows = [["task success in MuJoCo", _pct(tw.get("task_success"))],
                     ["agreement with the kinematic check", _pct(tw.get("agreement_with_kinematic"))],
                     ["objects' final gap to the kinematic poses, median / max [mm]",
                      f"{_fmt(g.get('median', 0) * 1e3)} / {_fmt(g.get('max', 0) * 1e3)}"],
                     ["deepest contact [mm]", _fmt(tw.get("max_penetration_m", 0) * 1e3)],
                     ["demos starting with objects in contact", _esc(tw.get("demos_starting_in_contact", 0))],
                     ["replay wall time", f"{tw.get('wall_time_s', 0):.1f} s"]]
            html += "<h3>The physics twin (the written demos replayed in MuJoCo)</h3>" + _table(["", ""], trows)
    return html


def _compare_section(m: dict) -> str | None:
    """``--compare-oa``: the same demos with avoidance on and off, the gripper's and the arm's rates."""
    c = m.get("compare_oa")
    if not c:
        return None
    on, off = c["oa_on"], c["oa_off"]
    rows = [["gripper collision rate", _pct(on.get("collision_rate")), _pct(off.get("collision_rate"))]]
    if "arm_collision_rate" in on or "arm_collision_rate" in off:
        rows.append(["arm collision rate", _pct(on.get("arm_collision_rate")), _pct(off.get("arm_collision_rate"))])
    for k in ("dtw_pos_m", "min_clearance", "arm_min_clearance"):
        if k in on.get("summary", {}) and k in off.get("summary", {}):
            label, sc = _METRICS[k]
            q = "min" if k in _CLEARANCES else "mean"
            rows.append([_esc(f"{label}, {q}"), _fmt(on["summary"][k][q] * sc), _fmt(off["summary"][k][q] * sc)])
    rows.append(["synthesis wall time [s]", _fmt(on.get("synthesis_wall_time_s")), _fmt(off.get("synthesis_wall_time_s"))])
    note = (f'<p class="muted">DTW position ratio on / off: {_fmt(c.get("dtw_pos_ratio_on_over_off"))}. '
            "The run as written is the one with avoidance "
            f"{'on' if m.get('obstacle_avoidance') else 'off'}; with a robot its arm rate is after the robot "
            "stage's redraws, the other run's as drawn.</p>")
    return _table(["", "avoidance on", "avoidance off"], rows) + note


def _metrics_table(m: dict) -> str:
    ref = m.get("expert_reference", {})
    rows = []
    for k, s in m["summary"].items():
        label, sc = _METRICS.get(k, (k, 1.0))
        # The expert against itself: DTW, goal and writing error are 0 by definition.
        e = ref.get(k, 0.0 if k in ("dtw_pos_m", "dtw_ori_rad", "goal_err_pos_m", "goal_err_ori_rad",
                                    "writing_error") else None)
        e = None if e is None else float(e) * sc
        rows.append([_esc(label)] + [_fmt(s[q] * sc) for q in ("mean", "std", "min", "median", "max")] + [_fmt(e)])
    return _table(["metric", "mean", "std", "min", "median", "max", "expert (reference)"], rows)


def _worst(per: list[dict], key: str, largest: bool, k: int = 5) -> list[dict]:
    rows = [r for r in per if isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool)]
    rows.sort(key=lambda r: r[key], reverse=largest)
    return rows[:k]


def _worst_paths_png(demos_h5: Path, expert_pos: np.ndarray | None, groups: dict[str, list[str]]) -> bytes | None:
    """Top views of the worst demos' paths against the expert, one panel per ranking."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not demos_h5.is_file():
        return None
    from .io.teleop_h5 import read_teleop_h5

    fig, axes = plt.subplots(1, len(groups), figsize=(5.2 * len(groups), 4.2), squeeze=False)
    # the demos in the task frame, as the expert (read in the conventions the file records)
    for ax, (title, keys) in zip(axes[0], groups.items()):
        if expert_pos is not None:
            ax.plot(expert_pos[:, 0], expert_pos[:, 1], "k-", lw=2.2, label="expert")
        for key in keys:
            p = read_teleop_h5(demos_h5, key).pos
            ax.plot(p[:, 0], p[:, 1], lw=1.2, label=key)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()


def _episode_frames(out: Path, m: dict, n_demos: int) -> list[np.ndarray] | None:
    """Frames of the first ``n_demos`` rendered demos, cameras side by side, from demos.h5 or the zarr."""
    import h5py

    cams = m.get("outputs", {}).get("cameras") or []
    if not cams:
        return None
    h5 = out / "demos.h5"
    if h5.is_file():
        with h5py.File(h5, "r") as f:
            keys = f["data"].attrs.get("fte_camera_keys", [])
            keys = json.loads(keys) if isinstance(keys, (str, bytes)) else [str(k) for k in keys]  # a JSON list
            demos = [k for k in sorted(f["data"].keys(), key=lambda s: int(s.split("_")[-1]))
                     if not f[f"data/{k}"].attrs.get("fte_expert", False)][:n_demos]
            bgr = f["data"].attrs.get("fte_channel_order", "rgb") == "bgr"
            if keys and demos and all(k in f[f"data/{d}/obs"] for d in demos for k in keys):
                return [np.concatenate(row, axis=1)[..., ::-1] if bgr else np.concatenate(row, axis=1) for d in demos
                        for row in zip(*(f[f"data/{d}/obs/{k}"][()] for k in keys))]
    z = out / "dataset.zarr"
    if z.is_dir():
        import zarr

        from .io.image_codecs import register_codecs

        register_codecs()
        g = zarr.open_group(str(z), mode="r")
        keys = [k for k in g["data"].array_keys() if k.startswith("rgb_")]
        keys.sort()
        ends = np.asarray(g["meta/episode_ends"][:])
        stop = int(ends[min(n_demos, len(ends)) - 1])
        imgs = [np.asarray(g[f"data/{k}"][:stop]) for k in keys]
        frames = np.concatenate(imgs, axis=2)
        if dict(g.attrs.get("fte", {})).get("channel_order", "rgb") == "bgr":  # the Spot's order: shown as RGB
            frames = frames[..., ::-1]
        return list(frames)
    return None


def preview_mp4(frames: list[np.ndarray], fps: float) -> bytes:
    """H.264 MP4 (yuv420p) of RGB frames (H, W, 3) uint8, via PyAV; an odd size is cropped to even."""
    import av

    h, w = frames[0].shape[:2]
    h2, w2 = h - h % 2, w - w % 2
    buf = io.BytesIO()
    with av.open(buf, "w", format="mp4") as c:
        st = c.add_stream("libx264", rate=int(round(fps)))
        st.width, st.height, st.pix_fmt = w2, h2, "yuv420p"
        st.options = {"crf": "28", "preset": "veryfast"}
        for fr in frames:
            for pkt in st.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(fr[:h2, :w2]), format="rgb24")):
                c.mux(pkt)
        for pkt in st.encode():
            c.mux(pkt)
    return buf.getvalue()


def write_synth_report(out_dir: str | Path, *, preview_demos: int = 3) -> Path:
    """Write ``out_dir/report.html`` for a finished ``fte synth`` run; returns its path.

    Parameters
    ----------
    out_dir : the run's output folder (metrics.json, plots/, demos.h5, datasets)
    preview_demos : how many rendered demos the MP4 preview shows
    """
    out = Path(out_dir)
    mj = out / "metrics.json"
    if not mj.is_file():
        raise FteError(f"{mj}: no such file; report.html is written from a finished run's metrics.json")
    m = json.loads(mj.read_text())
    plots = out / "plots"
    sections = [("summary", "Run summary", _table(["", ""], _summary_rows(m, out)))]
    task = _task_section(m)
    if task:
        sections.append(("task", "The task: success, validity, the physics twin", task))
    robot = _robot_section(m)
    if robot:
        sections.append(("robot", "The robot stage", robot))
    comp = _compare_section(m)
    if comp:
        sections.append(("compare", "Obstacle avoidance on and off (same samples)", comp))
    sections.append(("metrics", "Metrics (per demo, against the expert)", _metrics_table(m)))
    ov = [p for p in ("overlay_3d.png", "overlay_top.png", "collisions_top.png", "letters.png", "segments.png")
          if (plots / p).is_file()]
    if ov:
        sections.append(("overlays", "Paths", "<div class=\"grid\">" + "".join(
            _img(plots / p, p) for p in ov) + "</div>"))
    if (plots / "dtw_hist.png").is_file():
        sections.append(("histograms", "Histograms (DTW, clearance, goal error)", _img(plots / "dtw_hist.png",
                                                                                       "histograms")))
    groups, lists = {}, []
    per = _per_demo(m)
    flags, texts = _flag_keys(per), _text_keys(per)
    # the arm's clearance where the run has one: the gripper's is the same everywhere on a task
    # whose obstacles only the arm can reach
    clear = "arm_min_clearance" if any("arm_min_clearance" in r for r in per) else "min_clearance"
    for key, largest, title in (("dtw_pos_m", True, "largest position DTW"),
                                (clear, False, "smallest arm clearance" if clear != "min_clearance"
                                 else "smallest clearance")):
        worst = _worst(per, key, largest)
        if not worst:
            continue
        cols = [key] + [k for k in ("dtw_pos_m", "min_clearance", "arm_min_clearance") if k != key
                        and any(k in r for r in worst)]
        flagc = [k for k in ("collided", "arm_collided") if any(k in r for r in worst)] + flags
        groups[title] = [str(r["key"]) for r in worst]
        lists.append(f"<h3>{_esc(title)}</h3>" + _table(
            ["demo (demos.h5 data/…)"] + [_label(k) for k in cols] + [_label(k).removesuffix(" [share]") for k in flagc]
            + list(texts),
            [[_esc(r["key"])] + [_fmt(None if r.get(k) is None else r[k] * _METRICS.get(k, (k, 1.0))[1]) for k in cols]
             + [_fmt(r.get(k)) for k in flagc] + [_text(r.get(k)) for k in texts] for r in worst]))
    if lists:
        expert = None
        try:
            from .io.loaders import load_demo

            from .io.conventions import Conventions

            rec = m.get("outputs", {}).get("conventions")  # for an expert that records none
            expert = load_demo(m["expert"], conventions=Conventions.from_record(rec) if rec else None).pos
        except Exception:  # noqa: BLE001 (the expert may have moved since the run; paths still show)
            expert = None
        png = _worst_paths_png(out / "demos.h5", expert, groups)
        sections.append(("worst", "Worst demos", "".join(lists) + (
            f'<img alt="worst demos paths" src="{_png_uri(png)}">' if png else "")))
    contact = sorted(plots.glob("contact_*.png")) if plots.is_dir() else []
    if contact:
        sections.append(("cameras", "Camera contact sheets", "".join(
            f"<h3>{_esc(p.stem.removeprefix('contact_'))}</h3>{_img(p, p.name)}" for p in contact)))
    frames = _episode_frames(out, m, preview_demos)
    if frames:
        try:
            mp4 = preview_mp4(frames, m.get("outputs", {}).get("rate_hz") or 10)
        except ImportError:
            mp4 = None
        if mp4:
            sections.append(("preview", f"Preview: the first {preview_demos} rendered demos", (
                f'<video controls muted loop playsinline src="data:video/mp4;base64,'
                f'{base64.b64encode(mp4).decode("ascii")}"></video>'
                f'<p class="muted">cameras side by side: {_esc(", ".join(m["outputs"]["cameras"]))}; '
                f'{len(frames)} frames at {m["outputs"].get("rate_hz")} Hz</p>')))
    return _write(out, _page(f"fte synth: {m.get('task', '')}", sections))


def write_bench_report(out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html`` for a finished ``fte bench`` run (bench.json, plots/); returns its path."""
    out = Path(out_dir)
    bj = out / "bench.json"
    if not bj.is_file():
        raise FteError(f"{bj}: no such file; report.html is written from a finished bench's bench.json")
    r = json.loads(bj.read_text())
    methods = list(r["methods"])
    summary = [["task", _esc(r["task"])], ["demos per method", _esc(r["num_demos"])], ["seed", _esc(r["seed"])],
               ["fte version", _version()], ["methods", _esc(", ".join(methods))],
               ["total wall time", f"{r.get('total_wall_time_s', 0):.1f} s"],
               ["expert", f"<code>{_esc(r.get('expert', ''))}</code>"]]
    rows = []
    keys = [k for k in _METRICS if all(k in r["methods"][mm]["summary"] for mm in methods)]
    for k in keys:
        label, sc = _METRICS[k]
        cells = []
        for mm in methods:
            s = r["methods"][mm]["summary"][k]
            cells.append(_fmt(s["mean"] * sc) if k.endswith("collided") or "[share]" in label else
                         _fmt(s["min"] * sc) + " (min)" if k in _CLEARANCES else
                         f"{_fmt(s['mean'] * sc)} ± {_fmt(s['std'] * sc)}")
        rows.append([_esc(label)] + cells)
    rows.append(["time per demo [ms]"] + [_fmt(r["methods"][mm]["time_per_demo_s"] * 1e3) for mm in methods])
    if "speedup" in r:
        ref = r.get("speedup_reference", "fte-oa")
        rows.append([_esc(f"time per demo relative to {ref} (lower is faster)")]
                    + [_fmt(r["speedup"][mm]) + "×" for mm in methods])
    sections = [("summary", "Run summary", _table(["", ""], summary)),
                ("methods", "Method comparison (same samples)", _table(["metric"] + methods, rows))]
    plots = out / "plots"
    figs = [p for p in ("bench_metrics.png", "bench_paths.png") if (plots / p).is_file()]
    if figs:
        sections.append(("plots", "Plots", "".join(_img(plots / p, p) for p in figs)))
    return _write(out, _page(f"fte bench: {r['task']}", sections))
