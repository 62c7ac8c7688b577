"""Every bad input of the issue-12 list is one ``fte: error:`` line naming it, exit 1, and no file.

Each case builds its input in a fresh folder, runs the real ``fte`` entry point in process and
checks: exit status 1, exactly one ``fte: error:`` line on stderr, that line names the input (a
file name or an option value), no traceback, and nothing created under the run's output folder
(for --example runs: no ``example/`` either).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from fte.cli import main
from fte.examples import write_example

SRC = Path(__file__).resolve().parents[1] / "src"


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad-input")
    write_example("write-a", d / "write-a", scene_assets=False)
    write_example("push-pick-place", d / "ppp", scene_assets=False)
    return d


def _copy_task(base: Path, tmp: Path, name: str = "write-a") -> Path:
    dst = tmp / "task"
    shutil.copytree(base / name, dst)
    return dst / "task.yaml"


def _edit_yaml(path: Path, **changes) -> Path:
    cfg = yaml.safe_load(path.read_text())
    cfg.update(changes)
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def _edit_expert(task: Path, edit) -> Path:
    with h5py.File(task.parent / "expert.h5", "r+") as f:
        edit(f["data/demo_0/obs"])
    return task.parent / "expert.h5"


def _empty_ply(path: Path) -> Path:
    props = "".join(f"property float {p}\n" for p in
                    ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
                     "rot_0", "rot_1", "rot_2", "rot_3"])
    path.write_bytes(f"ply\nformat binary_little_endian 1.0\nelement vertex 0\n{props}end_header\n".encode())
    return path


# Each case: (argv builder (base, tmp, out) -> argv, the text the error must name).
def c_empty_npz(b, t, out):
    task = _copy_task(b, t)
    (task.parent / "expert.npz").write_bytes(b"")
    _edit_yaml(task, expert="expert.npz")
    return ["synth", str(task), "--out", str(out)], "expert.npz"


def c_empty_npz_segment(b, t, out):
    (t / "empty.npz").write_bytes(b"")
    return ["segment", str(t / "empty.npz")], "empty.npz"


def c_binary_task(b, t, out):
    (t / "task.yaml").write_bytes(bytes(range(256)) * 4)
    return ["synth", str(t / "task.yaml"), "--out", str(out)], "task.yaml"


def c_latin1_task(b, t, out):
    (t / "task.yaml").write_bytes("name: caf\xe9\nexpert: expert.h5\n".encode("latin-1"))
    return ["synth", str(t / "task.yaml"), "--out", str(out)], "UTF-8"


def c_h5_as_task(b, t, out):
    return ["synth", str(b / "write-a" / "expert.h5"), "--out", str(out)], "HDF5"


def c_ply_as_task(b, t, out):
    return ["synth", str(_empty_ply(t / "scene.ply")), "--out", str(out)], "scene.ply"


def _ex(*extra):
    def case(b, t, out):
        return ["synth", "--example", "write-a", "--out", str(out), *extra], extra[-1] if extra else "write-a"
    return case


def c_num_demos_huge(b, t, out):
    return ["synth", str(_copy_task(b, t)), "--out", str(out), "--num-demos", "1000000000"], "GiB"


def c_out_is_file(b, t, out):
    (t / "afile").write_text("x")
    return ["synth", "--example", "write-a", "--out", str(t / "afile")], "afile"


def c_out_under_file(b, t, out):
    (t / "afile").write_text("x")
    return ["synth", "--example", "write-a", "--out", str(t / "afile" / "sub")], "afile"


def c_out_read_only(b, t, out):
    if os.geteuid() == 0:  # root writes through permission bits; procfs refuses everyone
        return ["synth", "--example", "write-a", "--out", "/proc/fte-out"], "/proc/fte-out"
    ro = t / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return ["synth", "--example", "write-a", "--out", str(ro / "out")], "ro/out"


def c_out_empty(b, t, out):
    return ["synth", "--example", "write-a", "--out", ""], "--out"


def _zero_scene(render: bool):
    def case(b, t, out):
        task = _copy_task(b, t, "ppp")
        _empty_ply(task.parent / "empty.ply")
        _edit_yaml(task, scene={"source": "empty.ply"})
        extra = ["--render"] if render else ["--no-render", "--avoid"]
        return ["synth", str(task), "--out", str(out), *extra], "empty.ply"
    return case


def c_duplicate_key(b, t, out):
    task = _copy_task(b, t)
    task.write_text(task.read_text() + "\nname: again\n")
    return ["synth", str(task), "--out", str(out)], "duplicate key 'name'"


def c_marks_length(b, t, out):
    task = _copy_task(b, t)

    def edit(obs):
        n = obs["eef_pos"].shape[0]
        flags = np.zeros(n - 7, dtype=np.uint8)
        flags[[40, 90]] = 1
        del obs["marks"]
        obs.create_dataset("marks", data=flags)
    _edit_expert(task, edit)
    return ["synth", str(task), "--out", str(out)], "obs/marks"


def c_external_link(b, t, out):
    task = _copy_task(b, t)

    def edit(obs):
        del obs["eef_pos"]
        obs["eef_pos"] = h5py.ExternalLink("gone.h5", "/eef_pos")
    _edit_expert(task, edit)
    return ["synth", str(task), "--out", str(out)], "external link"


def _far(offset):
    def case(b, t, out):
        task = _copy_task(b, t)

        def edit(obs):
            p = obs["eef_pos"][()].astype(np.float64) + offset
            del obs["eef_pos"]
            obs.create_dataset("eef_pos", data=p)
        _edit_expert(task, edit)
        return ["synth", str(task), "--out", str(out)], "robot base frame"
    return case


def c_spz_bomb(b, t, out):
    import struct
    import zlib

    co = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    data = co.compress(struct.pack("<IIIBBBB", 0x5053474E, 2, 10, 0, 12, 0, 0))
    data += b"".join(co.compress(bytes(1 << 20)) for _ in range(16)) + co.flush()
    (t / "bomb.spz").write_bytes(data)
    np.save(t / "pts.npy", np.random.default_rng(0).normal(size=(100, 3)))
    return ["align", str(t / "bomb.spz"), "--target", str(t / "pts.npy"), "--out", str(out / "T.json")], "bomb.spz"


def c_unknown_option(b, t, out):
    return ["synth", "--exmaple", "write-a", "--out", str(out)], "did you mean --example"


def _robot_edit(b, t, out, **changes):
    task = _copy_task(b, t)
    cfg = yaml.safe_load(task.read_text())
    cfg["robot"].update(changes)
    task.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return task


def c_gripper_nan(b, t, out):
    return ["synth", str(_robot_edit(b, t, out, gripper_map=[float("nan"), 0.0])), "--out", str(out)], \
        "robot.gripper_map"


def c_gripper_inf(b, t, out):
    return ["synth", str(_robot_edit(b, t, out, gripper_map=[float("inf"), 0.0])), "--out", str(out)], \
        "robot.gripper_map"


def c_rest_q_nan(b, t, out):
    return ["synth", str(_robot_edit(b, t, out, rest_q=[float("nan")] * 6)), "--out", str(out)], "robot.rest_q"


def c_inverted_limits(b, t, out):
    from fte.robot.model import spot_arm_options

    o = spot_arm_options()
    urdf = Path(o.urdf).read_text()
    import re

    # swap lower and upper of every limit: lower > upper
    inv = re.sub(r'lower="([^"]+)" upper="([^"]+)"', lambda m: f'lower="{abs(float(m.group(2))) + 1}" '
                 f'upper="{-abs(float(m.group(1))) - 1}"', urdf)
    (t / "spot.urdf").write_text(inv)
    (t / "meshes").symlink_to(Path(o.urdf).parent / "meshes")  # the URDF's relative mesh paths
    task = _copy_task(b, t)
    cfg = yaml.safe_load(task.read_text())
    robot = {k: v for k, v in cfg["robot"].items() if k != "preset"}
    robot.update(urdf=str(t / "spot.urdf"), package_dirs=list(o.package_dirs), arm_joints=list(o.arm_joints),
                 tool_frame=o.tool_frame, gripper_joints=list(o.gripper_joints),
                 tool_offset={"pos": list(o.tool_offset.pos), "quat_xyzw": list(o.tool_offset.quat_xyzw)})
    cfg["robot"] = robot
    task.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return ["synth", str(task), "--out", str(out)], "limits inverted"


def c_align_q_nan(b, t, out):
    np.save(t / "pts.npy", np.random.default_rng(0).normal(size=(100, 3)))
    return ["align", str(_empty_ply(t / "s.ply")), "--robot", str(_copy_task(b, t)), "--q", "nan", "0", "0", "0",
            "0", "0", "--out", str(out / "T.json")], "--q nan"


def _camera_key(key, index=0, name="ppp", named=None):
    def case(b, t, out):
        task = _copy_task(b, t, name)
        cfg = yaml.safe_load(task.read_text())
        cfg["cameras"][index]["key"] = key
        task.write_text(yaml.safe_dump(cfg, sort_keys=False))
        return ["synth", str(task), "--out", str(out)], named or f"cameras[{index}].key"
    return case


def c_corrupt_h5(b, t, out):
    task = _copy_task(b, t)
    h5 = task.parent / "expert.h5"
    data = bytearray(h5.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = bytes(4096)  # a damaged stretch in the middle
    h5.write_bytes(bytes(data))
    return ["synth", str(task), "--out", str(out)], "expert.h5"


def c_timestamps_ns(b, t, out):
    task = _copy_task(b, t)

    def edit(obs):
        ts = np.arange(obs["eef_pos"].shape[0]) * 1e-9
        del obs["t"]
        obs.create_dataset("t", data=ts)
    _edit_expert(task, edit)
    return ["synth", str(task), "--out", str(out)], "timestamps"


def c_workers_huge(b, t, out):
    return ["synth", "--example", "write-a", "--out", str(out), "--workers", str(2**70)], "--workers"


def c_ray_garbage(b, t, out):
    return ["synth", "--example", "write-a", "--out", str(out), "--ray-address", "garbage"], "garbage"


def c_ray_unreachable(b, t, out):
    return ["synth", "--example", "write-a", "--out", str(out), "--ray-address", "127.0.0.1:9"], "127.0.0.1:9"


def c_gsplat_no_cuda(b, t, out):
    return ["synth", "--example", "push-pick-place", "--out", str(out), "--renderer", "gsplat"], "gsplat"


def c_config_key_typo(b, t, out):
    task = _copy_task(b, t)
    cfg = yaml.safe_load(task.read_text())
    cfg["synth"]["num_demo"] = cfg["synth"].pop("num_demos")
    task.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return ["synth", str(task), "--out", str(out)], "synth.num_demo: Extra inputs are not permitted (did you mean " \
        "'num_demos'?)"


CASES = {
    "zero-byte npz expert": c_empty_npz,
    "zero-byte npz segment": c_empty_npz_segment,
    "binary TASK.yaml": c_binary_task,
    "latin-1 TASK.yaml": c_latin1_task,
    "h5 as TASK.yaml": c_h5_as_task,
    "ply as TASK.yaml": c_ply_as_task,
    "seed -1": _ex("--seed", "-1"),
    "seed 2**63": _ex("--seed", str(2**63)),
    "seed 2**64": _ex("--seed", str(2**64)),
    "batch-size 0": _ex("--batch-size", "0"),
    "batch-size -1": _ex("--batch-size", "-1"),
    "num-demos 0": _ex("--num-demos", "0"),
    "num-demos 1e9": c_num_demos_huge,
    "out is a file": c_out_is_file,
    "out under a file": c_out_under_file,
    "out read-only": c_out_read_only,
    "out empty": c_out_empty,
    "zero-Gaussian scene, render": _zero_scene(True),
    "zero-Gaussian scene, avoid": _zero_scene(False),
    "duplicate YAML key": c_duplicate_key,
    "obs/marks length": c_marks_length,
    "eef_pos external link": c_external_link,
    "eef_pos + 1e12": _far(1e12),
    "eef_pos + 5e6 (UTM)": _far(5e6),
    "spz decompression bomb": c_spz_bomb,
    "misspelt option": c_unknown_option,
    # issue 21
    "robot gripper_map NaN": c_gripper_nan,
    "robot gripper_map inf": c_gripper_inf,
    "robot rest_q NaN": c_rest_q_nan,
    "robot joint limits inverted": c_inverted_limits,
    "align --robot --q nan": c_align_q_nan,
    "camera key '.'": _camera_key("."),
    "camera key = state key eef_pos": _camera_key("eef_pos"),
    "camera key = another camera's key": _camera_key("images_0", index=2, named="dataset keys must be unique"),
    "corrupted bytes in the expert h5": c_corrupt_h5,
    "timestamps 1e-9 s apart": c_timestamps_ns,
    "workers 2**70": c_workers_huge,
    "ray-address garbage": c_ray_garbage,
    "ray-address unreachable": c_ray_unreachable,
    "renderer gsplat without CUDA": c_gsplat_no_cuda,
    "config key typo": c_config_key_typo,
}


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*")) if root.exists() else []


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_bad_input_is_one_clear_error(case, base, tmp_path, capsys):
    out = tmp_path / "out"
    argv, named = CASES[case](base, tmp_path, out)
    before = {p for p in tmp_path.rglob("*")}
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = [ln for ln in err.splitlines() if ln.startswith("fte: error:")]
    assert len(lines) == 1, err
    assert named in lines[0], lines[0]
    assert "Traceback" not in err
    assert not _files(out), f"created {_files(out)}"
    assert {p for p in tmp_path.rglob("*")} == before, "files created beside the output folder"


def test_broken_pipe_exits_quietly(base):
    # `fte segment X | head -1`: the reader has gone before fte writes (closed at once here, so
    # the write always meets a closed pipe).
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    p = subprocess.Popen([sys.executable, "-m", "fte.cli", "segment", str(base / "write-a" / "expert.h5")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    p.stdout.close()
    err = p.stderr.read().decode()
    rc = p.wait(timeout=60)
    assert err == "", err
    assert rc == 1


# the output folder (issue 21): fte never touches what it did not write ---------------------------
def _fte_folder(out: Path, files: dict, command: str = "synth") -> Path:
    """A folder as fte's ``command`` publishes it (through the real staging and manifest)."""
    from fte.runs.folder import OutputFolder, Staging

    with OutputFolder(out, command=command) as folder:
        st = Staging(folder)
        for rel, text in files.items():
            (st.dir / rel).parent.mkdir(parents=True, exist_ok=True)
            (st.dir / rel).write_text(text)
        st.publish("t")
    return out


_SYNTH_OUT = {"demos.h5": "h5", "metrics.json": "{}", "report.html": "<html>", "plots/a.png": "png"}


def f_bench_user_files(b, t, out):
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    return ["bench", "--example", "write-a", "--out", str(out), "--num-demos", "2"], "notes.txt"


def f_bench_edited_example(b, t, out):
    write_example("write-a", out / "example", scene_assets=False)
    y = out / "example" / "task.yaml"
    y.write_text(y.read_text() + "\n# my edit\n")
    return ["bench", "--example", "write-a", "--out", str(out), "--num-demos", "2"], "does not overwrite"


def f_bench_into_synth(b, t, out):
    _fte_folder(out, _SYNTH_OUT)
    return ["bench", "--example", "write-a", "--out", str(out), "--num-demos", "2"], "fte synth"


def f_bench_into_synth_overwrite(b, t, out):
    _fte_folder(out, _SYNTH_OUT)
    return ["bench", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--overwrite"], \
        "plots: in the way (the output of fte synth)"


def f_example_write_user_task(b, t, out):
    out.mkdir()
    (out / "task.yaml").write_text("my task")
    (out / "expert.h5").write_text("my expert")
    return ["example", "write", "write-a", str(out), "--overwrite"], "task.yaml: in the way"


def f_user_file_in_plots(b, t, out):
    _fte_folder(out, _SYNTH_OUT)
    (out / "plots" / "notes.txt").write_text("mine")
    return ["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--overwrite"], \
        "plots/notes.txt"


def f_user_folder_plots(b, t, out):
    (out / "plots").mkdir(parents=True)
    (out / "plots" / "mine.png").write_text("mine")
    return ["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--overwrite"], \
        "plots: in the way"


def _manifest_naming(name):
    def case(b, t, out):
        import json

        victim = t / "victim.txt"
        victim.write_text("victim")
        _fte_folder(out, _SYNTH_OUT)
        m = json.loads((out / ".fte-manifest.json").read_text())
        m["written"][name if name != "ABS" else str(victim)] = {"kind": "file", "sha256": "0" * 64, "size": 6,
                                                               "by": "synth"}
        (out / ".fte-manifest.json").write_text(json.dumps(m))
        return ["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2"], \
            name if name != "ABS" else str(victim)
    return case


def f_manifest_claims_user_file(b, t, out):
    import hashlib
    import json

    _fte_folder(out, _SYNTH_OUT)
    (out / "notes.txt").write_text("mine")
    m = json.loads((out / ".fte-manifest.json").read_text())
    m["written"]["notes.txt"] = {"kind": "file", "sha256": hashlib.sha256(b"other").hexdigest(), "size": 4,
                                 "by": "synth"}
    (out / ".fte-manifest.json").write_text(json.dumps(m))
    return ["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2"], "notes.txt"


def _symlinked(name, target_is_dir):
    def case(b, t, out):
        victim = t / ("victim_dir" if target_is_dir else "victim.txt")
        if target_is_dir:
            victim.mkdir()
            (victim / "keep.txt").write_text("victim")
        else:
            victim.write_text("victim")
        out.mkdir()
        (out / name).symlink_to(victim)
        return ["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2"], name
    return case


def f_user_file_like_temporary(b, t, out):
    out.mkdir()
    (out / ".demos.h5.k2j3h4.tmp").write_text("mine")
    return ["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2"], ".demos.h5.k2j3h4.tmp"


def _resume_record(kind):
    def case(b, t, out):
        (out / ".fte-shards").mkdir(parents=True)
        if kind == "dir":
            (out / ".fte-shards" / "run.json").mkdir()
        else:
            (out / ".fte-shards" / "run.json").write_text("[1, 2]")
        return ["synth", str(_copy_task(b, t)), "--out", str(out), "--num-demos", "2", "--resume", "--quiet",
                "--no-plots"], "run.json"
    return case


def f_missing_numcodecs(b, t, out):
    # `pip install .` then the push-pick-place example: its datasets need the 'datasets' extra.
    return ["synth", "--example", "push-pick-place", "--out", str(out)], \
        "pip install 'follow-the-expert[datasets]'"


def f_segment_plot_over_user_png(b, t, out):
    out.mkdir()
    (out / "seg.png").write_bytes(b"my picture")
    return ["segment", str(b / "write-a" / "expert.h5"), "--plot", str(out / "seg.png")], "seg.png: in the way"


def f_eval_out_over_user_file(b, t, out):
    out.mkdir()
    (out / "m.json").write_text("mine")
    return ["eval", str(b / "write-a" / "expert.h5"), "--expert", str(b / "write-a" / "expert.h5"), "--out",
            str(out / "m.json")], "m.json: in the way"


def f_align_out_over_user_file(b, t, out):
    out.mkdir()
    (out / "T.json").write_text("mine")
    np.save(t / "pts.npy", np.random.default_rng(0).normal(size=(100, 3)))
    return ["align", str(_empty_ply(t / "s.ply")), "--target", str(t / "pts.npy"), "--out", str(out / "T.json")], \
        "T.json: in the way"


FOLDER_CASES = {
    "segment --plot over a user's PNG": f_segment_plot_over_user_png,
    "eval --out over a user's file": f_eval_out_over_user_file,
    "align --out over a user's file": f_align_out_over_user_file,
    "bench into a folder with user files": f_bench_user_files,
    "bench into an edited example/": f_bench_edited_example,
    "bench into a finished synth output": f_bench_into_synth,
    "bench --overwrite into a finished synth output": f_bench_into_synth_overwrite,
    "example write over the user's task.yaml, expert.h5": f_example_write_user_task,
    "--overwrite, a user's file inside fte's plots/": f_user_file_in_plots,
    "--overwrite, a user's folder named plots": f_user_folder_plots,
    "manifest names ../victim.txt": _manifest_naming("../victim.txt"),
    "manifest names an absolute path": _manifest_naming("ABS"),
    "manifest claims a user's file": f_manifest_claims_user_file,
    ".fte.lock a symlink to a user's file": _symlinked(".fte.lock", False),
    ".fte-shards a symlink to a user's folder": _symlinked(".fte-shards", True),
    ".fte-manifest.json a symlink": _symlinked(".fte-manifest.json", False),
    "a user file named like an fte temporary": f_user_file_like_temporary,
    "--resume, run.json a list": _resume_record("list"),
    "--resume, run.json a folder": _resume_record("dir"),
    "datasets without numcodecs": f_missing_numcodecs,
}


def _snapshot(root: Path) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_symlink():
            out[str(p)] = ("link", os.readlink(p))
        elif p.is_file():
            out[str(p)] = p.read_bytes()
        else:
            out[str(p)] = "dir"
    return out


@pytest.mark.parametrize("case", list(FOLDER_CASES), ids=list(FOLDER_CASES))
def test_an_output_folder_fte_did_not_write_is_one_clear_error(case, base, tmp_path, capsys, monkeypatch):
    if case == "datasets without numcodecs":
        monkeypatch.setitem(sys.modules, "numcodecs", None)  # not importable, as after `pip install .`
    out = tmp_path / "out"
    argv, named = FOLDER_CASES[case](base, tmp_path, out)
    before = _snapshot(tmp_path)
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = [ln for ln in err.splitlines() if ln.startswith("fte: error:")]
    assert len(lines) == 1, err
    assert named in lines[0], lines[0]
    assert "Traceback" not in err
    assert _snapshot(tmp_path) == before, "created or changed files"


def test_overwrite_with_a_user_file_in_stale_plots_keeps_it(base, tmp_path, capsys):
    # --no-plots: fte's old plots/ is a stale output; only fte's own files of it go.
    out = _fte_folder(tmp_path / "out", _SYNTH_OUT)
    (out / "plots" / "notes.txt").write_text("mine")
    assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--no-plots", "--quiet",
                 "--no-report", "--overwrite"]) == 0
    assert sorted(p.name for p in (out / "plots").iterdir()) == ["notes.txt"]
    assert (out / "plots" / "notes.txt").read_text() == "mine"
    assert not (out / "report.html").exists()  # fte's stale report.html went


def test_ray_address_in_the_environment_alone_runs_in_process(base, tmp_path, monkeypatch):
    monkeypatch.setenv("RAY_ADDRESS", "garbage")
    out = tmp_path / "out"
    assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--quiet", "--no-plots",
                 "--no-report"]) == 0
    assert not (out / ".fte-shards").exists() and (out / "demos.h5").is_file()


def test_single_output_files_replace_only_their_own(base, tmp_path, capsys):
    # segment --plot writes beside the user's files; a second run replaces fte's own PNG.
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    png = d / "seg.png"
    for _ in range(2):
        assert main(["segment", str(base / "write-a" / "expert.h5"), "--plot", str(png), "--quiet"]) == 0
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert capsys.readouterr().out == ""  # --quiet
    assert sorted(p.name for p in d.iterdir()) == [".fte-manifest.json", "notes.txt", "seg.png"]


_NOT_INSTALLED = ("zarr", "numcodecs", "pyarrow", "av", "imagecodecs", "ray", "ompl", "torch", "gsplat")


def test_after_pip_install_dot_the_first_example_runs_and_the_others_name_their_extra(tmp_path, monkeypatch,
                                                                                      capsys):
    # As after `pip install .` (no extras): none of the optional packages can be imported.
    for m in _NOT_INSTALLED:
        monkeypatch.setitem(sys.modules, m, None)
    out = tmp_path / "write-a"
    assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--quiet"]) == 0
    assert (out / "demos.h5").is_file() and (out / "report.html").is_file()
    capsys.readouterr()
    for argv, line in (
            (["synth", "--example", "push-pick-place"], "fte: error: output.formats [dp-zarr] needs zarr, numcodecs; "
             "output.formats [lerobot] needs pyarrow, av, not installed: pip install 'follow-the-expert[datasets]'"),
            (["synth", "--example", "write-a", "--workers", "2"],
             "fte: error: --workers needs ray, not installed: pip install 'follow-the-expert[ray]'"),
            (["synth", "--example", "write-a", "--method", "planner"], "fte: error: the planner baseline (--method "
             "planner) needs ompl, not installed: pip install 'follow-the-expert[planner]'"),
            (["bench", "--example", "write-a"], "fte: error: fte bench's planner needs ompl, not installed: pip "
             "install 'follow-the-expert[planner]'")):
        o = tmp_path / "o"
        assert main([*argv, "--out", str(o)]) == 1
        assert capsys.readouterr().err.strip() == line
        assert not o.exists()
