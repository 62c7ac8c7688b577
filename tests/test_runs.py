"""Runs at scale (fte.runs): shards merged into the files an unsharded run writes, resume, Ray,
failed shards, the output folder's lock, stale temporaries, foreign files, a full disk."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from _outputs import differences, read_outputs

from fte.errors import FteError
from fte.examples import write_example
from fte.pipeline import run_synth
from fte.runs.folder import SHARDS_DIR, STAGING_DIR

SRC = Path(__file__).resolve().parents[1] / "src"
FAST = dict(quiet=True, plots=False, formats=("dp-zarr", "lerobot"), render=False)


@pytest.fixture(scope="module")
def task(tmp_path_factory) -> Path:
    """write-a, outside every output folder (so every run records the same expert path)."""
    d = tmp_path_factory.mktemp("task")
    return write_example("write-a", d, scene_assets=False)


@pytest.fixture(scope="module")
def reference(task, tmp_path_factory) -> dict:
    """An unsharded run of 12 demos: demos.h5, dataset.zarr, lerobot/."""
    out = tmp_path_factory.mktemp("ref")
    run_synth(task, out, num_demos=12, **FAST)
    assert not (out / SHARDS_DIR).exists()
    return read_outputs(out)


@pytest.mark.parametrize("size", [1, 5, 12])
def test_shards_merge_into_the_unsharded_files(task, reference, tmp_path, size):
    run_synth(task, tmp_path, num_demos=12, shard_size=size, **FAST)
    assert differences(reference, read_outputs(tmp_path)) == []
    assert not (tmp_path / SHARDS_DIR).exists()  # removed once published


def test_a_failing_shard_is_retried_reported_and_resumed(task, reference, tmp_path, monkeypatch):
    monkeypatch.setenv("FTE_FAIL_SHARDS", "4")
    with pytest.raises(FteError, match=r"1 of 3 shards failed \(demos 4\.\.7 after 3 attempts.*--resume"):
        run_synth(task, tmp_path, num_demos=12, shard_size=4, **FAST)
    root = tmp_path / SHARDS_DIR
    assert not (tmp_path / "demos.h5").exists() and not (tmp_path / "metrics.json").exists()
    done = {p.parent.name: p.stat().st_mtime_ns for p in root.glob("shard-*/shard.json")}
    assert sorted(done) == ["shard-0000000-0000004", "shard-0000008-0000012"]
    monkeypatch.delenv("FTE_FAIL_SHARDS")
    seen = []
    import fte.runs.runner as runner

    orig = runner.run_one
    monkeypatch.setattr(runner, "run_one", lambda work, arg, s, r, k: seen.append(s.start) or orig(work, arg, s, r, k))
    run_synth(task, tmp_path, num_demos=12, resume=True, **FAST)  # the shard size comes from the run
    assert seen == [4]
    assert differences(reference, read_outputs(tmp_path)) == []


def test_resume_redoes_a_shard_whose_files_do_not_verify(task, tmp_path, monkeypatch):
    monkeypatch.setenv("FTE_FAIL_SHARDS", "8")
    with pytest.raises(FteError):
        run_synth(task, tmp_path, num_demos=12, shard_size=4, **FAST)
    monkeypatch.delenv("FTE_FAIL_SHARDS")
    bad = tmp_path / SHARDS_DIR / "shard-0000004-0000008" / "demos.h5"
    bad.write_bytes(bad.read_bytes()[:-10] + b"x" * 10)  # a half-written file
    import fte.runs.runner as runner

    seen, orig = [], runner.run_one
    monkeypatch.setattr(runner, "run_one", lambda work, arg, s, r, k: seen.append(s.start) or orig(work, arg, s, r, k))
    run_synth(task, tmp_path, num_demos=12, resume=True, **FAST)
    assert sorted(seen) == [4, 8]


def test_resume_refuses_shards_of_other_settings(task, tmp_path, monkeypatch):
    monkeypatch.setenv("FTE_FAIL_SHARDS", "0")
    with pytest.raises(FteError):
        run_synth(task, tmp_path, num_demos=8, shard_size=4, **FAST)
    monkeypatch.delenv("FTE_FAIL_SHARDS")
    with pytest.raises(FteError, match="other settings"):
        run_synth(task, tmp_path, num_demos=8, seed=3, resume=True, **FAST)


def _ray():
    return pytest.importorskip("ray", reason="the Ray tests need the 'ray' extra (pip install 'follow-the-expert[ray]')")


@pytest.mark.slow  # an end-to-end run; CI runs it with -m slow
def test_ray_two_workers_write_the_unsharded_files(task, reference, tmp_path):
    _ray()
    run_synth(task, tmp_path, num_demos=12, shard_size=5, workers=2, **FAST)
    assert differences(reference, read_outputs(tmp_path)) == []


@pytest.mark.slow
def test_ray_one_worker_and_a_failing_task(task, reference, tmp_path, monkeypatch):
    _ray()
    run_synth(task, tmp_path / "one", num_demos=12, shard_size=5, workers=1, **FAST)
    assert differences(reference, read_outputs(tmp_path / "one")) == []
    monkeypatch.setenv("FTE_FAIL_SHARDS", "5")
    with pytest.raises(FteError, match=r"demos 5\.\.9 after 3 attempts"):
        run_synth(task, tmp_path / "fail", num_demos=12, shard_size=5, workers=2, **FAST)
    done = sorted(p.parent.name for p in (tmp_path / "fail" / SHARDS_DIR).glob("shard-*/shard.json"))
    assert done == ["shard-0000000-0000005", "shard-0000010-0000012"]


@pytest.mark.slow  # an end-to-end run; CI runs it with -m slow
def test_single_process_path_does_not_import_ray(task, tmp_path):
    code = ("import sys\nfrom fte.pipeline import run_synth\n"
            f"run_synth({str(task)!r}, {str(tmp_path)!r}, num_demos=4, shard_size=2, quiet=True, plots=False, "
            "render=False)\nprint('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(SRC)})
    assert out.stdout.strip().splitlines()[-1] == "False"


# the output folder ---------------------------------------------------------------------------
def _hold_lock(out: Path):
    code = ("import sys, time\nfrom fte.runs.folder import OutputFolder\n"
            f"with OutputFolder({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONPATH": str(SRC)})
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_run_into_a_locked_folder_fails_at_once(task, tmp_path):
    stale = tmp_path / ".demos.h5.abc123.tmp"
    p = _hold_lock(tmp_path)
    try:
        stale.write_bytes(b"being written by the other run")
        t0 = time.perf_counter()
        with pytest.raises(FteError, match=rf"another fte run \(pid {p.pid}\) is writing into this folder"):
            run_synth(task, tmp_path, num_demos=2, **FAST)
        assert time.perf_counter() - t0 < 5  # at once, before any work
        assert stale.exists()  # the other run's temporary is left alone
    finally:
        p.kill()
        p.wait()


def test_what_a_dead_run_left_is_removed_and_user_files_named_like_temporaries_are_kept(task, tmp_path):
    staging = tmp_path / STAGING_DIR
    (staging / "gen-4242" / ".dataset.zarr.a1b2c3.tmp").mkdir(parents=True)
    (staging / "FTE-STAGING").write_text("")  # fte's mark: what a killed run staged
    (tmp_path / SHARDS_DIR / "shard-0000000-0000002").mkdir(parents=True)
    mine = tmp_path / ".demos.h5.k2j3h4.tmp"
    mine.write_bytes(b"a user's file")
    with pytest.raises(FteError, match=r"holds files fte did not write \(\.demos\.h5\.k2j3h4\.tmp\)"):
        run_synth(task, tmp_path, num_demos=2, **FAST)
    assert not staging.exists() and mine.read_bytes() == b"a user's file"
    run_synth(task, tmp_path, num_demos=2, overwrite=True, **FAST)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".demos.h5.k2j3h4.tmp", ".fte-manifest.json",
                                                          "dataset.zarr", "demos.h5", "lerobot", "metrics.json"]
    assert mine.read_bytes() == b"a user's file"


def test_foreign_files_are_refused_unless_overwrite(task, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(FteError, match=r"holds files fte did not write \(notes\.txt\)"):
        run_synth(task, tmp_path, num_demos=2, **FAST)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    run_synth(task, tmp_path, num_demos=2, overwrite=True, **FAST)
    assert (tmp_path / "notes.txt").read_text() == "mine"  # accepted, not removed
    (tmp_path / "notes.txt").unlink()
    run_synth(task, tmp_path, num_demos=2, **FAST)  # fte's own outputs: no --overwrite needed
    # a file put inside an output fte wrote makes it foreign
    (tmp_path / "dataset.zarr" / "extra.bin").write_bytes(b"1")
    with pytest.raises(FteError, match="dataset.zarr/extra.bin"):
        run_synth(task, tmp_path, num_demos=2, **FAST)
    with pytest.raises(FteError, match=r"dataset.zarr: in the way \(fte did not write dataset.zarr/extra.bin\)"):
        run_synth(task, tmp_path, num_demos=2, overwrite=True, **FAST)  # never deleted, even so
    assert (tmp_path / "dataset.zarr" / "extra.bin").read_bytes() == b"1"


@pytest.mark.slow  # an end-to-end run; CI runs it with -m slow
def test_stale_outputs_of_another_task_are_cleared(task, tmp_path):
    run_synth(task, tmp_path, num_demos=2, quiet=True, render=False, formats=("lerobot",))
    assert (tmp_path / "plots" / "letters.png").exists() and (tmp_path / "lerobot").exists()
    cfg = yaml.safe_load(task.read_text())
    cfg.pop("writing", None)
    cfg.pop("success", None)  # its writing_error predicate needs the writing section
    other = task.parent / "no_writing.yaml"
    other.write_text(yaml.safe_dump(cfg))
    run_synth(other, tmp_path, num_demos=2, quiet=True, render=False)
    assert not (tmp_path / "plots" / "letters.png").exists()  # the old plots/ went with the old run
    assert not (tmp_path / "lerobot").exists()  # not written by this run: fte's stale output
    assert (tmp_path / "plots" / "segments.png").exists()


def _fte(*args, **kw):
    return subprocess.run([sys.executable, "-m", "fte.cli", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(SRC), **kw.pop("env", {})}, **kw)


@pytest.mark.slow  # an end-to-end run; CI runs it with -m slow
def test_an_edited_example_is_never_overwritten(tmp_path):
    r = _fte("synth", "--example", "write-a", "--out", tmp_path, "--num-demos", "2", "--quiet", "--no-plots")
    assert r.returncode == 0, r.stderr
    r = _fte("synth", "--example", "write-a", "--out", tmp_path, "--num-demos", "2", "--quiet", "--no-plots")
    assert r.returncode == 0, r.stderr  # unchanged: reused
    y = tmp_path / "example" / "task.yaml"
    y.write_text(y.read_text().replace("num_demos: 256", "num_demos: 3"))
    before = y.read_text()
    for extra in ([], ["--overwrite"]):
        r = _fte("synth", "--example", "write-a", "--out", tmp_path, "--num-demos", "2", "--quiet", *extra)
        assert r.returncode == 1 and r.stderr.startswith("fte: error: ") and "does not overwrite" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    assert y.read_text() == before
    r = _fte("synth", y, "--out", tmp_path, "--quiet", "--no-plots")  # the edited task runs as asked
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "metrics.json").read_text())["num_demos"] == 3


# a full disk ---------------------------------------------------------------------------------
def _assert_nothing_published(out: Path):
    left = sorted(p.name for p in out.iterdir()) if out.exists() else []
    assert set(left) <= {".fte.lock", ".fte-manifest.json", SHARDS_DIR}, left
    # only completed shards stay (for --resume); nothing half-written
    shards = [p for p in (out / SHARDS_DIR).glob("shard-*") if p.is_dir()]
    assert all((p / "shard.json").exists() for p in shards), shards


def test_no_space_in_process_publishes_nothing(task, tmp_path, monkeypatch):
    # The last writer to finish hits a full disk: the others are finished but must not be published.
    from fte.io.lerobot import LeRobotWriter

    def full(self):
        raise OSError(errno.ENOSPC, "No space left on device", str(self._tmp))

    monkeypatch.setattr(LeRobotWriter, "_finish", full)
    for kw in ({}, {"shard_size": 1}):
        with pytest.raises(FteError) as e:
            run_synth(task, tmp_path, num_demos=3, **FAST, **kw)
        assert str(e.value) == f"{tmp_path}: no space left on device"
        _assert_nothing_published(tmp_path)


def _fail_on_call(monkeypatch, cls, name, n, exc, after=False):
    """Make ``cls.name`` raise ``exc`` on its ``n``-th call (1-based; ``after``: and every later
    one); returns the names of the threads that called it."""
    orig, calls = getattr(cls, name), []

    def f(self, *a, **k):
        calls.append(threading.current_thread().name)
        if len(calls) == n or (after and len(calls) > n):
            raise exc
        return orig(self, *a, **k)

    monkeypatch.setattr(cls, name, f)
    return calls


@pytest.mark.parametrize("kw", [{}, {"shard_size": 4}])
def test_a_write_failing_in_the_writer_thread_publishes_nothing(task, tmp_path, monkeypatch, kw):
    # The zarr writer fails from the 3rd demo on, in the background thread: the run raises that
    # error (a shard's, after its retries, in the report), every writer is aborted.
    from fte.io.zarr_dp import DPZarrWriter

    calls = _fail_on_call(monkeypatch, DPZarrWriter, "add_episode", 3, RuntimeError("zarr write failed"), after=True)
    with pytest.raises((RuntimeError, FteError), match="zarr write failed"):
        run_synth(task, tmp_path, num_demos=12, **FAST, **kw)
    assert "fte-writer" in calls  # the writes ran in the writer thread
    _assert_nothing_published(tmp_path)
    assert not list(tmp_path.glob(".*.tmp"))


def test_no_space_in_the_writer_thread_is_one_error(task, tmp_path, monkeypatch):
    from fte.io.lerobot import LeRobotWriter

    _fail_on_call(monkeypatch, LeRobotWriter, "add_episode", 2, OSError(errno.ENOSPC, "No space left on device"))
    with pytest.raises(FteError) as e:
        run_synth(task, tmp_path, num_demos=6, **FAST)
    assert str(e.value) == f"{tmp_path}: no space left on device"
    _assert_nothing_published(tmp_path)


def test_a_merge_failing_while_shards_run_publishes_nothing_and_resumes(task, reference, tmp_path, monkeypatch):
    # A sharded run merges each shard in a background thread while the next ones run; the LeRobot
    # writer of the merge fails on episode 6 (the second shard): nothing is published, the
    # completed shards stay, and --resume merges them into the unsharded run's files.
    from fte.io.lerobot import LeRobotWriter

    calls = _fail_on_call(monkeypatch, LeRobotWriter, "add_episode", 6, RuntimeError("encoder failed"))
    with pytest.raises(RuntimeError, match="encoder failed"):
        run_synth(task, tmp_path, num_demos=12, shard_size=4, **FAST)
    assert set(calls) == {"fte-merge"}
    _assert_nothing_published(tmp_path)
    assert not list(tmp_path.glob(".*.tmp"))
    monkeypatch.undo()
    import fte.runs.runner as runner

    seen, orig = [], runner.run_one
    monkeypatch.setattr(runner, "run_one", lambda work, arg, s, r, k: seen.append(s.start) or orig(work, arg, s, r, k))
    run_synth(task, tmp_path, num_demos=12, resume=True, **FAST)
    assert len(seen) < 3  # at least the shards done before the failure were kept
    assert differences(reference, read_outputs(tmp_path)) == []


def test_shards_complete_out_of_order_are_merged_in_order(task, reference, tmp_path, monkeypatch):
    # As on Ray: the runner reports shards complete in any order; the merge still takes them in
    # demo order (and the outputs are the unsharded run's).
    import fte.runs.runner as runner

    orig = runner.run_shards

    def shuffled(work, arg, shards, root, key, *, on_complete=None, **kw):
        done = []
        out = orig(work, arg, shards, root, key, on_complete=done.append, **kw)
        for s in reversed(done):
            on_complete(s)
        return out

    import fte.pipeline  # noqa: F401 (run_shards is imported inside _run_sharded)

    monkeypatch.setattr(runner, "run_shards", shuffled)
    from fte.runs.merge import ShardMerge

    order = []
    orig_add = ShardMerge.add
    monkeypatch.setattr(ShardMerge, "add", lambda self, folder: order.append(Path(folder).name) or orig_add(self, folder))
    run_synth(task, tmp_path, num_demos=12, shard_size=5, **FAST)
    assert order == sorted(order) and len(order) == 3
    assert differences(reference, read_outputs(tmp_path)) == []


@pytest.fixture
def tiny_disk(tmp_path, request):
    size = getattr(request, "param", "2m")  # a tmpfs of this size
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    yield d
    subprocess.run(["umount", str(d)], check=False)


def test_a_run_estimated_larger_than_the_disk_is_refused_before_any_work(tiny_disk):
    out = tiny_disk / "o"
    r = _fte("synth", "--example", "write-a", "--num-demos", "64", "--out", out, "--quiet",
             "--format", "dp-zarr", "--format", "lerobot")
    assert r.returncode == 1
    assert r.stderr.strip().startswith(f"fte: error: {out}: the run needs about 0.00998 GB on disk (64 demos")
    assert not out.exists()


@pytest.mark.parametrize("tiny_disk,args", [("2m", []), pytest.param("3500k", ["--shard-size", "4"],
                                                                       marks=pytest.mark.slow)],
                         indirect=["tiny_disk"])
def test_a_full_disk_is_one_line_and_leaves_nothing(tiny_disk, args):
    # Within the estimate (about 1.6 MB for 10 demos, 3.1 MB with the shards beside the merged
    # outputs) but more than the disk holds once written.
    out = tiny_disk / "o"
    r = _fte("synth", "--example", "write-a", "--num-demos", "10", "--out", out, "--quiet",
             "--format", "dp-zarr", "--format", "lerobot", *args)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [f"fte: error: {out}: no space left on device"]
    _assert_nothing_published(out)
    # completed shards, as tmpfs counts them (whole pages per file and folder)
    kept = sum(-(-f.stat().st_size // 4096) * 4096 if f.is_file() else 4096
               for f in (out / SHARDS_DIR).rglob("*"))
    assert shutil.disk_usage(tiny_disk).used - kept < 200_000  # every temporary removed


# kill and resume, rendered ----------------------------------------------------------------------
@pytest.mark.slow
def test_kill_after_the_first_shard_then_resume(tmp_path):
    d = tmp_path / "task"
    write_example("push-pick-place", d, scene_assets=False)
    cfg = yaml.safe_load((d / "task.yaml").read_text())
    cam = {**cfg["cameras"][0], "width": 64, "height": 48}
    cfg["cameras"] = [cam]
    small = d / "small.yaml"
    small.write_text(yaml.safe_dump(cfg))
    args = ["synth", small, "--num-demos", "12", "--quiet", "--no-plots"]
    ref = tmp_path / "ref"
    r = _fte(*args, "--out", ref)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "fte.cli", *map(str, args), "--out", str(out), "--shard-size", "4"],
                         env={**os.environ, "PYTHONPATH": str(SRC)}, stderr=subprocess.PIPE)
    deadline = time.time() + 600
    while not list((out / SHARDS_DIR).glob("shard-*/shard.json")):
        assert p.poll() is None and time.time() < deadline, p.stderr.read() if p.poll() is not None else "timeout"
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (out / "demos.h5").exists()
    done = sorted(x.parent.name for x in (out / SHARDS_DIR).glob("shard-*/shard.json"))
    assert done and len(done) < 3
    r = _fte(*args, "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    a, b = read_outputs(ref), read_outputs(out)
    key = cam.get("key", "images_0")  # the examples' scene camera keeps its own key (images_1)
    assert a["dataset.zarr"][f"data/rgb_{key}"].shape == (sum(a["dataset.zarr"]["meta/episode_ends"][-1:]), 48, 64, 3)
    assert differences(a, b) == []


def test_a_second_run_into_the_same_folder_accepts_its_own_report(tmp_path):
    # report.html is written after the outputs are published; it joins the manifest, so the next
    # run into --out sees it as fte's own output, not a foreign file.
    from fte.cli import main

    out = tmp_path / "out"
    for _ in range(2):
        assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "3", "--quiet",
                     "--no-plots"]) == 0
    assert (out / "report.html").is_file()
    (out / "notes.txt").write_text("mine")
    assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "3", "--quiet",
                 "--no-plots"]) == 1


# publishing is atomic as a whole ------------------------------------------------------------------
_PUBLISH = """
import sys
from pathlib import Path
from fte.runs.folder import OutputFolder, Staging
out, gen = Path(sys.argv[1]), sys.argv[2]
with OutputFolder(out) as folder:
    folder.check(["demos.h5", "metrics.json", "plots"] + (["lerobot"] if gen == "old" else []))
    st = Staging(folder)
    (st.dir / "demos.h5").write_text(gen + " demos")
    (st.dir / "metrics.json").write_text(gen + " metrics")
    (st.dir / "plots").mkdir()
    (st.dir / "plots" / ("a.png" if gen == "old" else "b.png")).write_text(gen)
    if gen == "old":  # written by the old run only: the new one removes it as stale
        (st.dir / "lerobot" / "meta").mkdir(parents=True)
        (st.dir / "lerobot" / "meta" / "info.json").write_text("{}")
    st.publish("t")
"""


def _tree(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_text() for p in sorted(out.rglob("*"))
            if p.is_file() and p.name not in (".fte.lock",) and STAGING_DIR not in p.parts}


def _publish(out: Path, gen: str, kill_at: int | None = None) -> int:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    env.pop("FTE_KILL_AT_PUBLISH_STEP", None)
    if kill_at is not None:
        env["FTE_KILL_AT_PUBLISH_STEP"] = str(kill_at)
    return subprocess.run([sys.executable, "-c", _PUBLISH, str(out), gen], env=env, capture_output=True).returncode


def test_a_kill_before_any_rename_of_the_publish_leaves_the_old_or_the_new_outputs(tmp_path):
    from fte.runs.folder import recover

    ref = {}
    for gen in ("old", "new"):
        d = tmp_path / f"ref-{gen}"
        assert _publish(d, "old") == 0
        if gen == "new":
            assert _publish(d, "new") == 0
        ref[gen] = {k: v for k, v in _tree(d).items() if k != ".fte-manifest.json"}
    assert ref["old"]["lerobot/meta/info.json"] == "{}" and "lerobot/meta/info.json" not in ref["new"]
    outcomes = []
    for k in range(1, 30):
        out = tmp_path / f"kill-{k}"
        assert _publish(out, "old") == 0
        rc = _publish(out, "new", kill_at=k)
        if rc == 0:  # past the last step: the publish had fewer renames
            break
        assert rc == -signal.SIGKILL
        recover(out)  # what the next command into the folder does first
        got = {n: v for n, v in _tree(out).items() if n != ".fte-manifest.json"}
        assert got in (ref["old"], ref["new"]), (k, got)
        outcomes.append("old" if got == ref["old"] else "new")
        assert not (out / STAGING_DIR).exists() and not (out / ".fte.lock").exists()
        assert _publish(out, "new") == 0  # the next plain run works, without --overwrite
        assert {n: v for n, v in _tree(out).items() if n != ".fte-manifest.json"} == ref["new"]
    # journal; 3 outputs x (old aside, new in); the stale lerobot/ aside; manifest; journal removed
    assert k == 11 and outcomes == ["old"] + ["new"] * 9, outcomes


def test_ctrl_c_on_a_sharded_run_names_resume(tmp_path, monkeypatch, capsys):
    import fte.runs.runner as runner
    from fte.cli import main

    orig = runner.run_one

    def interrupted(work, arg, s, r, k):
        if s.start > 0:
            raise KeyboardInterrupt
        return orig(work, arg, s, r, k)

    monkeypatch.setattr(runner, "run_one", interrupted)
    out = tmp_path / "out"
    rc = main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "4", "--shard-size", "2",
               "--quiet", "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 130
    assert err.strip() == (f"fte: interrupted; 1 completed shard kept in {out / SHARDS_DIR}: rerun the same command "
                           "with --resume to continue")


def test_a_run_larger_than_the_free_disk_is_refused(tmp_path):
    from fte.task.preflight import check_disk

    free = shutil.disk_usage(tmp_path).free
    est = {"demos": 256, "images": 73216, "bytes": free + 10**9}
    with pytest.raises(FteError, match=r"needs about .* GB on disk \(256 demos, 73216 images\), .* GB are free"):
        check_disk(tmp_path / "new", est)
    check_disk(tmp_path / "new", {**est, "bytes": free // 4})  # fits
    with pytest.raises(FteError, match="shards and merged outputs"):
        check_disk(tmp_path / "new", {**est, "bytes": free // 2 + 10**9}, sharded=True)
    assert not (tmp_path / "new").exists()


@pytest.mark.slow  # ten end-to-end runs
def test_a_kill_before_each_rename_of_a_real_run_then_a_plain_run(tmp_path):
    args = ["synth", "--example", "write-a", "--num-demos", "2", "--quiet", "--no-plots"]
    ref = {}
    for seed in (0, 1):
        d = tmp_path / f"ref{seed}"
        assert _fte(*args, "--out", d, "--seed", seed).returncode == 0
        ref[seed] = (d / "metrics.json").read_text()
    for k in range(1, 20):
        out = tmp_path / f"k{k}"
        assert _fte(*args, "--out", out, "--seed", 0).returncode == 0
        r = _fte(*args, "--out", out, "--seed", 1, env={"FTE_KILL_AT_PUBLISH_STEP": str(k)})
        if r.returncode == 0:
            break
        assert r.returncode == -signal.SIGKILL, r.stderr
        from fte.runs.folder import recover

        recover(out)
        m = json.loads((out / "metrics.json").read_text())
        assert (out / "metrics.json").read_text() in (ref[0], ref[1]) or m["seed"] in (0, 1)
        assert (out / "report.html").is_file() and (out / "demos.h5").is_file()
        r = _fte(*args, "--out", out, "--seed", 1)  # the next plain run works
        assert r.returncode == 0, r.stderr
    assert k > 5


def test_a_failed_run_leaves_no_folder_it_created(tmp_path, monkeypatch):
    import fte.pipeline
    from fte.cli import main

    def boom(*a, **k):
        raise RuntimeError("failed late")

    monkeypatch.setattr(fte.pipeline, "finish_run", boom)
    out = tmp_path / "new" / "out"
    with pytest.raises(RuntimeError, match="failed late"):
        main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--quiet", "--no-plots"])
    assert not (tmp_path / "new").exists()  # nor its parent, which the run created too


def test_the_estimate_of_the_default_rendered_run_matches_the_measured_size(tmp_path, capsys):
    # README "Large runs": 34.8 MB per rendered push-pick-place demo (dataset.zarr + lerobot/) with
    # its two colour cameras; the Spot rig adds a greyscale fisheye at a quarter of a colour camera's
    # bytes (measured 30.8 -> 34.5 MB a demo, +12 %), so about 10.2 GB for the default 256 at 143 frames a demo; the
    # estimate is printed before the run starts.
    from fte.examples import example_task
    from fte.pipeline import SynthRequest
    from fte.progress import Reporter
    from fte.task.preflight import check_synth, estimate_run

    from fte.motion.retime import retime_hesitations

    cfg, expert = example_task("push-pick-place", tmp_path / "example")
    e = estimate_run(cfg, 256, expert, SynthRequest())
    per_demo = int(np.ceil(retime_hesitations(expert, cfg.retime).duration * 10)) + 1  # the example retimes its expert
    assert per_demo == 121 and e["images"] == e["samples"] * 3 and e["samples"] == 256 * per_demo
    # measured: 34.8 MB for a demo of 143 frames (the expert's recorded 14.2 s)
    ref = 256 * 34.8e6 / 143 * per_demo * (2 + 0.25) / 2
    assert abs(e["bytes"] - ref) < 0.05 * ref
    assert 5 * 60 < e["seconds"] < 20 * 60  # 10.6 min measured (143 frames a demo)
    check_synth(cfg, 256, tmp_path / "out", expert=expert, request=SynthRequest(), reporter=Reporter(False))
    printed = capsys.readouterr()
    assert "this run: 256 demos, 30976 samples, 92928 images, about 8.6 GB on disk" in printed.out + printed.err
    assert not (tmp_path / "out").exists()
