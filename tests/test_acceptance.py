"""The issues' acceptance runs, on the built-in examples (fast ones by default, rendering marked slow)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fte.cli import main


# The issues' figures are for 256 demos (slow); a smaller run of the same demos 0..n-1 is the fast check.
@pytest.mark.parametrize("n", [48, pytest.param(256, marks=pytest.mark.slow)])
def test_push_pick_place_obstacle_avoidance(tmp_path, n):
    out = tmp_path / "ppp"
    assert main(["synth", "--example", "push-pick-place", "--out", str(out), "--no-render", "--no-plots",
                 "--compare-oa", "--quiet", "--num-demos", str(n)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    c = m["compare_oa"]
    assert m["num_demos"] == n
    assert c["oa_on"]["collision_rate"] == 0.0
    assert c["oa_off"]["collision_rate"] > 0.05  # the tool point itself hits the plant in some carries
    # The Spot's hand is what hits it without avoidance; with the hand-aware coupling and the
    # arm-collision redraws no written demo's arm collides.
    assert c["oa_off"]["arm_collision_rate"] > 0.4
    assert c["oa_on"]["arm_collision_rate"] == 0.0
    assert m["robot"]["after_rejection"]["arm_collision_rate"] == 0.0
    assert c["dtw_pos_ratio_on_over_off"] < 1.5
    assert m["summary"]["goal_err_pos_m"]["max"] < 5e-3  # every segment reaches its perturbed goal


@pytest.mark.parametrize("n", [48, pytest.param(256, marks=pytest.mark.slow)])
def test_write_a_letters(tmp_path, n):
    out = tmp_path / "wa"
    assert main(["synth", "--example", "write-a", "--out", str(out), "--quiet", "--num-demos", str(n)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["num_demos"] == n and m["summary"]["writing_error"]["mean"] < 0.078
    assert (out / "plots" / "letters.png").is_file()


@pytest.mark.slow
def test_push_pick_place_renders_and_exports_8(tmp_path):
    import h5py
    import zarr

    out = tmp_path / "ppp8"
    assert main(["synth", "--example", "push-pick-place", "--out", str(out), "--num-demos", "8", "--quiet"]) == 0
    with h5py.File(out / "demos.h5", "r") as f:
        assert "images_0" not in f["data/demo_0/obs"]  # images are stored once, in the datasets
    z = zarr.open(str(out / "dataset.zarr"), mode="r")
    im = z["data/rgb_images_0"]
    assert im.shape[1:] == (240, 320, 3) and np.asarray(im[im.shape[0] // 2]).std() > 10
    assert z["meta/episode_ends"].shape == (8,) and z["data/rgb_images_1"].shape[1:] == (240, 320, 3)
    assert z["data/rgb_images_2"].shape[1:] == (240, 320, 3)  # the body fisheye, at the same size
    assert json.loads((out / "lerobot" / "meta" / "info.json").read_text())["total_episodes"] == 8
    assert (out / "plots" / "contact_front.png").is_file() and (out / "plots" / "contact_hand.png").is_file()
