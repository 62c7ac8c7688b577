"""Figures a person would rather look at than read: path overlays, histograms, segments.

All functions write a PNG and return its path; they use the non-interactive Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_overlay_3d", "plot_overlay_top", "plot_histograms", "plot_segments", "plot_letters",
           "plot_collisions", "plot_contact_sheet", "plot_bench_bars", "plot_bench_overlays"]

_SEG_COLORS = plt.get_cmap("tab10")


def _save(fig, path: Path | str) -> Path:
    from .io.atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def _draw_shapes(ax, shapes, dims):
    """Objects with a size (the write-a board, boxes) as outlines: the box's edges in 3D, its footprint in 2D."""
    if not shapes:
        return
    corners = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    for n, (name, (pose, size)) in enumerate(shapes.items()):
        pose, size = np.asarray(pose, dtype=float), np.asarray(size, dtype=float)
        c = (corners * size) @ pose[:3, :3].T + pose[:3, 3]
        kw = dict(color="tab:purple", lw=1.4, alpha=0.9)
        if len(dims) == 3:
            for a in range(8):
                for b in range(a + 1, 8):
                    if np.sum(corners[a] != corners[b]) == 1:  # an edge: the corners differ on one axis
                        ax.plot(*c[[a, b]].T, **kw, label="objects (outline)" if n == 0 and a == 0 and b == 1 else None)
        else:
            from scipy.spatial import ConvexHull

            xy = c[:, dims]
            try:
                hull = xy[ConvexHull(xy).vertices]
            except Exception:  # noqa: BLE001 (a flat footprint: draw its bounding segment)
                hull = xy[[np.argmin(xy[:, 0]), np.argmax(xy[:, 0])]]
            ax.fill(*hull.T, facecolor="tab:purple", alpha=0.12, edgecolor="tab:purple", lw=1.4,
                    label="objects (outline)" if n == 0 else None)
        ax.text(*c.mean(0)[dims], f" {name}", fontsize=8, color="tab:purple")


def _draw_paths(ax, expert, demos, bounds, dims, max_demos=256, obstacles=None, objects=None, shapes=None):
    n = len(demos)
    step = max(1, n // max_demos)
    sel = demos[::step]
    alpha = float(np.clip(12.0 / max(len(sel), 1), 0.06, 0.6))
    if obstacles is not None and len(obstacles):
        pts = obstacles[:, dims]
        # Green and large enough to read under hundreds of paths.
        ax.scatter(*pts.T, s=2.0 if len(dims) == 3 else 1.2, c="tab:green", alpha=0.45, linewidths=0,
                   label="obstacles (density field)", rasterized=True)
    _draw_shapes(ax, shapes, dims)
    # One line collection per segment: hundreds of paths draw in a fraction of a second.
    is3d = len(dims) == 3
    for k in range(len(bounds) - 1):
        a, b = bounds[k], bounds[k + 1] + 1
        segs = sel[:, a:b][:, :, dims]
        if is3d:
            from mpl_toolkits.mplot3d.art3d import Line3DCollection

            ax.add_collection3d(Line3DCollection(segs, colors=[_SEG_COLORS(k % 10)], linewidths=0.6, alpha=alpha))
        else:
            from matplotlib.collections import LineCollection

            ax.add_collection(LineCollection(segs, colors=[_SEG_COLORS(k % 10)], linewidths=0.6, alpha=alpha))
    for k in range(len(bounds) - 1):
        a, b = bounds[k], bounds[k + 1] + 1
        ax.plot(*expert[a:b, dims].T, color="k", lw=2.0, label="expert" if k == 0 else None)
    ends = sel[:, bounds[1:-1]][:, :, dims].reshape(-1, len(dims))
    if len(ends):
        ax.scatter(*ends.T, s=4, c="crimson", alpha=min(1.0, alpha * 3), linewidths=0, label="segment boundaries")
    ax.scatter(*expert[bounds][:, dims].T, s=40, c="gold", edgecolors="k", zorder=5, label="expert boundaries")
    if objects:
        for name, p in objects.items():
            ax.scatter(*np.asarray(p)[dims], marker="x", s=50, c="tab:blue")
            ax.text(*np.asarray(p)[dims], f" {name}", fontsize=7, color="tab:blue")


def plot_overlay_3d(path, expert_pos, demos_pos, bounds, *, title="", obstacles=None, objects=None,
                    shapes=None) -> Path:
    """3D overlay of the expert (black) and synthesized end-effector paths, coloured by segment.

    Parameters
    ----------
    expert_pos : (T, 3) array, m
    demos_pos : (N, T, 3) array, m
    bounds : (K + 1,) int array of segment boundary samples
    obstacles : (M, 3) array, optional
        Points to show (e.g. subsampled Gaussian centres).
    objects : dict name -> (3,) position, optional
    shapes : dict name -> ((4, 4) pose, (3,) size m), optional
        Objects drawn as box outlines (a board, a box).
    """
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    _draw_paths(ax, np.asarray(expert_pos), np.asarray(demos_pos), np.asarray(bounds), [0, 1, 2],
                obstacles=obstacles, objects=objects, shapes=shapes)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    allp = np.concatenate([np.asarray(demos_pos).reshape(-1, 3), np.asarray(expert_pos)])
    lo, hi = allp.min(0), allp.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(max(c[2] - r, lo[2] - 0.02), c[2] + r)
    ax.set_title(title or f"{len(demos_pos)} synthesized paths and the expert")
    ax.legend(loc="upper left", fontsize=7)
    return _save(fig, path)


def plot_overlay_top(path, expert_pos, demos_pos, bounds, *, title="", obstacles=None, objects=None,
                     dims=(0, 1), labels=("x [m]", "y [m]"), shapes=None) -> Path:
    """The same overlay seen from above (x-y plane), equal axes."""
    fig, ax = plt.subplots(figsize=(8, 7))
    _draw_paths(ax, np.asarray(expert_pos), np.asarray(demos_pos), np.asarray(bounds), list(dims),
                obstacles=obstacles, objects=objects, shapes=shapes)
    ax.set_aspect("equal")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.grid(alpha=0.3)
    ax.set_title(title or f"top view: {len(demos_pos)} synthesized paths and the expert")
    ax.legend(loc="best", fontsize=7)
    return _save(fig, path)


def plot_histograms(path, metrics: dict[str, np.ndarray], *, title="") -> Path:
    """One histogram per metric (name -> (N,) values), mean marked."""
    items = [(k, np.asarray(v, dtype=float)) for k, v in metrics.items() if v is not None and len(v)]
    fig, axes = plt.subplots(1, max(len(items), 1), figsize=(4.2 * max(len(items), 1), 3.4), squeeze=False)
    for ax, (name, v) in zip(axes[0], items):
        v = v[np.isfinite(v)]
        ax.hist(v, bins=min(40, max(5, len(v) // 4)), color="tab:blue", alpha=0.8)
        if len(v):
            ax.axvline(v.mean(), color="crimson", lw=1.5, label=f"mean {v.mean():.4g}")
            ax.legend(fontsize=8)
        ax.set_xlabel(name)
        ax.set_ylabel("demos")
        from matplotlib.ticker import MaxNLocator

        ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts: no 0.5 demos with few demos
    fig.suptitle(title or "per-demo metrics")
    fig.tight_layout()
    return _save(fig, path)


def plot_segments(path, t, pos, gripper, bounds, *, labels=None, title="") -> Path:
    """Position components, speed and gripper over time, with segment boundaries and spans."""
    t = np.asarray(t)
    pos = np.asarray(pos)
    speed = np.linalg.norm(np.gradient(pos, t, axis=0), axis=1)
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for i, c in enumerate("xyz"):
        axes[0].plot(t, pos[:, i], label=c)
    axes[0].set_ylabel("position [m]")
    axes[0].legend(fontsize=8, ncol=3)
    axes[1].plot(t, speed, color="k")
    axes[1].set_ylabel("speed [m/s]")
    axes[2].plot(t, gripper, color="tab:purple")
    axes[2].set_ylabel("gripper\n(0 open, 1 closed)")
    axes[2].set_xlabel("t [s]")
    for k in range(len(bounds) - 1):
        a, b = t[bounds[k]], t[bounds[k + 1]]
        for ax in axes:
            ax.axvspan(a, b, color=_SEG_COLORS(k % 10), alpha=0.12)
            ax.axvline(a, color="0.3", lw=0.6, ls="--")
        name = labels[k] if labels and k < len(labels) and labels[k] else f"{k}"
        axes[0].text((a + b) / 2, axes[0].get_ylim()[1], name, ha="center", va="bottom", fontsize=7)
    fig.suptitle(title or "segments")
    fig.tight_layout()
    return _save(fig, path)


def plot_letters(path, expert_uv, expert_pen, demos_uv, demos_pen, *, n_show=24, errors=None, title="") -> Path:
    """Pen-down strokes in the writing plane: the expert and a grid of synthesized letters.

    Parameters
    ----------
    expert_uv : (T, 2) array, plane coordinates, m
    expert_pen : (T,) bool
    demos_uv : (N, T, 2) array
    demos_pen : (N, T) bool
    errors : (N,) array, optional
        Writing errors to print above each letter.
    """
    n = min(n_show, len(demos_uv))
    cols = 6
    rows = 1 + int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.0 * cols, 2.0 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()

    def draw(ax, uv, pen, color):
        breaks = np.flatnonzero(~pen)
        seg = np.split(np.arange(len(uv)), breaks)
        for s in seg:
            s = s[pen[s]]
            if len(s) > 1:
                ax.plot(uv[s, 0], uv[s, 1], color=color, lw=1.5)
        ax.set_aspect("equal")

    draw(axes[0, 0], np.asarray(expert_uv), np.asarray(expert_pen, bool), "k")
    axes[0, 0].set_title("expert", fontsize=8)
    idx = np.linspace(0, len(demos_uv) - 1, n).astype(int) if n else []
    for j, i in enumerate(idx):
        ax = axes[1 + j // cols, j % cols]
        draw(ax, np.asarray(demos_uv[i]), np.asarray(demos_pen[i], bool), "tab:blue")
        ax.set_title(f"#{i}" + (f"  err {errors[i]:.3f}" if errors is not None else ""), fontsize=7)
    fig.suptitle(title or "pen-down strokes in the writing plane")
    fig.tight_layout()
    return _save(fig, path)


def plot_collisions(path, expert_pos, runs, obstacles=None, *, title="") -> Path:
    """Top views, one per run, of all paths: colliding demos red, the others blue.

    Parameters
    ----------
    expert_pos : (T, 3) array
    runs : list of (label, SynthBatch) with ``extras["collided"]``
    obstacles : (M, 3) array, optional
    """
    from matplotlib.collections import LineCollection

    # The figure takes the data's aspect (equal axes), so no empty band is left around the panels.
    pts = [np.asarray(expert_pos)[:, :2]] + [np.asarray(b.pos)[..., :2].reshape(-1, 2) for _, b in runs]
    if obstacles is not None and len(obstacles):
        pts.append(np.asarray(obstacles)[:, :2])
    ext = np.ptp(np.concatenate(pts), axis=0) + 1e-9
    panel_h = float(np.clip(4.9 * ext[1] / ext[0], 2.5, 9.0))  # ~4.9 in of a 6 in panel is the axes
    fig, axes = plt.subplots(1, len(runs), figsize=(6.0 * len(runs), panel_h + 1.2), squeeze=False)
    for ax, (label, b) in zip(axes[0], runs):
        if obstacles is not None and len(obstacles):
            ax.scatter(obstacles[:, 0], obstacles[:, 1], s=0.3, c="tab:green", alpha=0.35, linewidths=0,
                       rasterized=True)
        col = np.asarray(b.extras["collided"], bool)
        for mask, color in ((~col, "tab:blue"), (col, "crimson")):
            if mask.any():
                ax.add_collection(LineCollection(b.pos[mask][:, :, :2], colors=color, linewidths=0.5,
                                                 alpha=float(np.clip(20.0 / mask.sum(), 0.08, 0.7))))
        ax.plot(expert_pos[:, 0], expert_pos[:, 1], color="k", lw=2, label="expert")
        ax.set_aspect("equal")
        ax.autoscale()
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{label}: {col.sum()} of {len(col)} collide ({col.mean():.1%})")
        ax.legend(loc="best", fontsize=7)
    fig.suptitle(title or "collisions")
    fig.tight_layout()
    return _save(fig, path)


def plot_contact_sheet(path, rows, *, title="") -> Path:
    """A grid of rendered frames: one row per demo, sampled across its duration.

    Parameters
    ----------
    rows : list of (demo index, list of (H, W, 3) uint8 frames, (F,) frame times in s)
    """
    n_r = len(rows)
    n_c = max(len(r[1]) for r in rows)
    h, w = rows[0][1][0].shape[:2]
    fig, axes = plt.subplots(n_r, n_c, figsize=(n_c * 2.4 * w / max(h, w) * 1.3, n_r * 2.4 * h / max(h, w) * 1.3),
                             squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for r, (i, frames, ts) in enumerate(rows):
        for c, (im, t) in enumerate(zip(frames, ts)):
            axes[r, c].imshow(im)
            axes[r, c].set_title(f"demo {i}, t={t:.1f} s", fontsize=7)
    fig.suptitle(title or "contact sheet")
    fig.tight_layout()
    return _save(fig, path)


_BENCH_PANELS = [
    ("dtw_pos_m", "DTW position [mm]", 1e3),
    ("dtw_ori_rad", "DTW orientation [deg]", float(np.degrees(1.0))),
    ("goal_err_pos_m", "goal error [mm]", 1e3),
    ("writing_error", "writing error", 1.0),
    ("collided", "collision rate [%]", 100.0),
    ("min_clearance", "min clearance", 1.0),
]


def plot_bench_bars(path, results: dict) -> Path:
    """One bar chart per metric (mean, std as error bar), one bar per method, plus time per demo."""
    methods = list(results["methods"])
    panels = [p for p in _BENCH_PANELS if all(p[0] in results["methods"][m]["summary"] for m in methods)]
    fig, axes = plt.subplots(1, len(panels) + 1, figsize=(3.3 * (len(panels) + 1), 3.4), squeeze=False)
    colors = [_SEG_COLORS(i % 10) for i in range(len(methods))]
    for ax, (key, label, scale) in zip(axes[0], panels):
        s = [results["methods"][m]["summary"][key] for m in methods]
        if key == "min_clearance":
            vals, err = [x["min"] * scale for x in s], None
        elif key == "collided":
            vals, err = [x["mean"] * scale for x in s], None
        else:
            vals, err = [x["mean"] * scale for x in s], [x["std"] * scale for x in s]
        ax.bar(methods, vals, yerr=err, color=colors, capsize=3)
        ax.set_title(label, fontsize=9)
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    ax = axes[0, -1]
    ax.bar(methods, [results["methods"][m]["time_per_demo_s"] * 1e3 for m in methods], color=colors)
    ax.set_yscale("log")
    ax.set_title("time per demo [ms] (log)", fontsize=9)
    ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    fig.suptitle(f"fte bench: {results['task']}, {results['num_demos']} demos per method")
    fig.tight_layout()
    return _save(fig, path)


def plot_bench_overlays(path, expert_pos, batches: dict, bounds, *, obstacles=None, title="") -> Path:
    """Top views of each method's synthesized paths (colliding demos red when measured)."""
    from matplotlib.collections import LineCollection

    n = len(batches)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 5.0), squeeze=False)
    for ax, (m, b) in zip(axes[0], batches.items()):
        if obstacles is not None and len(obstacles):
            ax.scatter(obstacles[:, 0], obstacles[:, 1], s=0.3, c="tab:green", alpha=0.3, linewidths=0, rasterized=True)
        col = np.asarray(b.extras.get("collided", np.zeros(b.n, bool)), bool)
        for mask, color in ((~col, "tab:blue"), (col, "crimson")):
            if mask.any():
                ax.add_collection(LineCollection(b.pos[mask][:, :, :2], colors=color, linewidths=0.5,
                                                 alpha=float(np.clip(20.0 / mask.sum(), 0.06, 0.7))))
        ax.plot(expert_pos[:, 0], expert_pos[:, 1], color="k", lw=1.8)
        ax.scatter(*expert_pos[bounds][:, :2].T, s=25, c="gold", edgecolors="k", zorder=5)
        ax.set_aspect("equal")
        ax.autoscale()
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{m}" + (f" ({col.mean():.0%} collide)" if "collided" in b.extras else ""))
    fig.suptitle(title or "synthesized paths per method")
    fig.tight_layout()
    return _save(fig, path)
