"""The lifecycle every output writer shares (fte.io.writer.StagedWriter), checked on each writer.

Staged in a temporary next to the target; ``finish`` completes it without publishing, ``publish``
renames it onto the target, ``abort`` (or an exception inside ``with``) removes everything.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from test_zarr_dp import make_episode

from fte.errors import FteError
from fte.io.lerobot import LeRobotWriter
from fte.io.teleop_h5 import TeleopH5Writer
from fte.io.writer import StagedWriter
from fte.io.zarr_dp import DPZarrWriter


def _teleop(path):
    w = TeleopH5Writer(path / "demos.h5")
    ep = make_episode(12, 0, cameras=())

    def add():
        w.add_demo("demo_0", ep.t, ep.eef_pos, ep.eef_quat_xyzw, ep.gripper)
    return w, add, path / "demos.h5"


def _zarr(path):
    w = DPZarrWriter(path / "dataset.zarr", cameras=("front",), image_shape=(12, 16), has_joints=True)
    return w, lambda: w.add_episode(make_episode(12, 0, cameras=("front",))), path / "dataset.zarr"


def _lerobot(path):
    w = LeRobotWriter(path / "lerobot", fps=10, cameras=("front",), image_shape=(12, 16))
    return w, lambda: w.add_episode(make_episode(12, 0, cameras=("front",), joints=False)), path / "lerobot"


WRITERS = {"teleop_h5": _teleop, "dp_zarr": _zarr, "lerobot": _lerobot}


def _temporaries(path):
    return sorted(p.name for p in path.iterdir() if p.name.startswith(".") and p.name.endswith(".tmp"))


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_finish_then_publish(tmp_path, kind):
    w, add, target = WRITERS[kind](tmp_path)
    assert isinstance(w, StagedWriter)
    assert len(_temporaries(tmp_path)) == 1 and not target.exists()
    add()
    w.finish()
    assert w.closed and not target.exists() and len(_temporaries(tmp_path)) == 1
    with pytest.raises(FteError, match="already closed"):
        add()
    w.publish()
    assert target.exists() and _temporaries(tmp_path) == []
    w.abort()  # after publishing: a no-op, the output stays
    assert target.exists()
    if kind == "teleop_h5":
        with h5py.File(target) as f:
            np.testing.assert_equal(f["data"].attrs["total"], 12)


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_abort_after_finish_leaves_nothing(tmp_path, kind):
    w, add, target = WRITERS[kind](tmp_path)
    add()
    w.finish()
    w.abort()
    assert not target.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_exception_inside_with_leaves_nothing(tmp_path, kind):
    w, add, target = WRITERS[kind](tmp_path)
    with pytest.raises(RuntimeError):
        with w:
            add()
            raise RuntimeError("boom")
    assert not target.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["dp_zarr", "lerobot"])
def test_closing_an_empty_dataset_fails_and_cleans_up(tmp_path, kind):
    w, _, target = WRITERS[kind](tmp_path)
    with pytest.raises(FteError, match="no episodes"):
        w.close()
    assert not target.exists() and list(tmp_path.iterdir()) == []
