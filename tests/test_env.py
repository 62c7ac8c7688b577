"""The closed-loop environments (fte.env): gymnasium's checker, the datasets' observations and
actions reproduced by a replay, the reference policies, policy-eval and its statistics.

The slow tests are the issue's done criteria at full size (50 held-out instances per example,
rendered replays of every example); the default suite runs small versions of each.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

gym = pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")

from fte.env import ENV_IDS, make_env  # noqa: E402
from fte.env.evaluate import evaluate_policy, wilson_interval  # noqa: E402
from fte.env.policies import DoNothing, ExpertReplay, NoisyReplay, rollout  # noqa: E402
from fte.env.spaces import ObsLayout, observation, target_from_action  # noqa: E402
from fte.errors import FteError  # noqa: E402
from fte.io.actions import actions_from_poses  # noqa: E402

EXAMPLES = ("push-pick-place", "sweep", "write-a")
_ENVS: dict = {}


def _env(name: str, **kw):
    # one environment per example and settings for the module (building one costs a few seconds)
    key = (name, tuple(sorted(kw.items())))
    if key not in _ENVS:
        _ENVS[key] = make_env(name, **kw)
    return _ENVS[key]


# -- spaces ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["delta", "absolute"])
@pytest.mark.parametrize("rot6d", ["columns", "rows"])
def test_actions_written_by_the_writers_decode_to_their_poses(kind, rot6d):
    rng = np.random.default_rng(3)
    n = 30
    pos = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0) + [0.5, 0.0, 0.2]
    quat = (Rotation.from_rotvec(rng.normal(0, 0.3, 3)) * Rotation.from_rotvec(
        np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0))).as_quat()
    g = rng.uniform(0, 1, n)
    acts = actions_from_poses(pos, quat, g, kind=kind, rot6d=rot6d)  # the dataset writers' encoding
    lay = ObsLayout(rot6d=rot6d, action=kind)
    p, q = pos[0], quat[0]
    for k in range(n - 1):
        p, q, gk = target_from_action(lay, acts[k], p, q)
        assert np.abs(p - pos[k + 1]).max() < 1e-5  # float32 actions
        assert (Rotation.from_quat(q).inv() * Rotation.from_quat(quat[k + 1])).magnitude() < 1e-5
        assert gk == pytest.approx(g[k + 1], abs=1e-6)


def test_observation_is_a_dataset_row():
    # rot6d by hand: the first two columns (or rows) of R, as fte.io.actions documents
    R = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    q = Rotation.from_matrix(R).as_quat()
    obj = np.eye(4)
    obj[:3, 3] = [0.1, 0.2, 0.3]
    for rot6d, r6 in (("columns", [R[0, 0], R[1, 0], R[2, 0], R[0, 1], R[1, 1], R[2, 1]]),
                      ("rows", [R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2]])):
        lay = ObsLayout(rot6d=rot6d, joint_names=("a", "b"), object_names=("box",), camera_keys=("images_0",),
                        image_shape={"images_0": (2, 3)})
        o = observation(lay, [1.0, 2.0, 3.0], q, 0.25, np.array([0.1, 0.2]), {"box": obj},
                        {"images_0": np.full((2, 3, 3), 7, np.uint8)})
        np.testing.assert_allclose(o["lowdim_ee_states"], [1, 2, 3, *r6, 0.25], atol=1e-6)
        assert o["lowdim_ee_states"].dtype == np.float32
        np.testing.assert_allclose(o["lowdim_object_box"], [0.1, 0.2, 0.3, 0, 0, 0, 1], atol=1e-7)
        assert o["rgb_images_0"].shape == (2, 3, 3) and o["rgb_images_0"].dtype == np.uint8


def test_bad_actions_are_errors():
    lay = ObsLayout()
    with pytest.raises(FteError, match="10 finite numbers"):
        target_from_action(lay, np.zeros(9), np.zeros(3), [0, 0, 0, 1])
    with pytest.raises(FteError, match="does not define a rotation"):
        target_from_action(lay, np.zeros(10), np.zeros(3), [0, 0, 0, 1])


# -- statistics -----------------------------------------------------------------------------------


def test_wilson_interval_closed_forms():
    z2 = 1.959963984540054 ** 2
    # no success: (0, z^2 / (n + z^2)); all: (n / (n + z^2), 1)
    assert wilson_interval(0, 3) == (0.0, pytest.approx(z2 / (3 + z2)))
    assert wilson_interval(50, 50) == (pytest.approx(50 / (50 + z2)), 1.0)
    lo, hi = wilson_interval(5, 10)  # the textbook value
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert wilson_interval(0, 0) == (0.0, 1.0)


# -- gymnasium ------------------------------------------------------------------------------------


def test_registered_ids():
    for env_id, example in ENV_IDS.items():
        spec = gym.spec(env_id)
        assert spec.kwargs["task"] == example
    env = gym.make("fte/WriteA-v0", render=False)  # through gymnasium's wrappers
    obs, _ = env.reset(seed=1)
    r = rollout(env, ExpertReplay(env), seed=1)
    assert r["info"]["success"] and r["info"]["instance_index"] == 1


@pytest.mark.parametrize("name", EXAMPLES)
def test_gymnasium_checker_passes(name):
    from gymnasium.utils.env_checker import check_env

    env = _env(name, render=False)
    check_env(env, skip_render_check=True)
    assert set(env.observation_space.spaces) >= {"lowdim_ee_states", "lowdim_joint_states"}


@pytest.mark.slow
@pytest.mark.parametrize("name", EXAMPLES)
def test_gymnasium_checker_passes_with_images(name):
    from gymnasium.utils.env_checker import check_env

    env = make_env(name, render=True, render_mode="rgb_array")
    check_env(env)
    keys = [k for k in env.observation_space.spaces if k.startswith("rgb_")]
    assert sorted(keys) == sorted(f"rgb_{k}" for k in env.cfg.camera_keys)


def test_instances_are_held_out_and_reproducible():
    env = _env("write-a", render=False)
    assert env.instance_seed != env.cfg.synth.seed
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a["lowdim_ee_states"], b["lowdim_ee_states"])
    assert np.abs(a["lowdim_ee_states"] - c["lowdim_ee_states"]).max() > 1e-3  # another start
    d, _ = env.reset()  # the next instance
    np.testing.assert_array_equal(d["lowdim_ee_states"], env.reset(seed=5)[0]["lowdim_ee_states"])


def test_unreachable_targets_are_clipped_and_counted():
    env = _env("write-a", render=False)
    obs, _ = env.reset(seed=0)
    a = np.array([0.1, 0, 0.1, 1, 0, 0, 0, 1, 0, 0], np.float32)  # 14 cm per step, out towards +x, +z
    for _ in range(30):
        obs, r, term, trunc, info = env.step(a)
    assert info["ik_clips"] + info["speed_clips"] > 0
    # where the arm went is where the observation says: the FK of the observed joints, the
    # Spot's hand in its body frame
    from fte.robot import tool_poses

    q = obs["lowdim_joint_states"][:env.robot.n].astype(np.float64)
    m = env.instances.conventions.ee_from_tool_matrices(tool_poses(env.robot, q))
    assert np.abs(m[:3, 3] - obs["lowdim_ee_states"][:3]).max() < 1e-5
    assert env.instances.conventions.frame == "body"
    assert np.linalg.norm(obs["lowdim_ee_states"][:3]) < 1.5  # within the arm's reach of its base, not 4 m away


# -- the replay test: stored actions reproduce the stored observations ----------------------------


def _synth(cfg, out, render: bool):
    from fte.pipeline import run_synth

    run_synth(cfg, out, num_demos=2, seed=7, render=render, formats=("dp-zarr",), plots=False, quiet=True)
    import h5py
    import zarr

    z = zarr.open_group(str(out / "dataset.zarr"), mode="r")
    with h5py.File(out / "demos.h5", "r") as f:
        ok = [bool(f[f"data/demo_{i}"].attrs["fte_task_success"]) for i in range(2)]
    return z, ok


def _psnr(a, b) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def _replay(env, z, e: int, ends):
    a0, a1 = (0 if e == 0 else int(ends[e - 1])), int(ends[e])
    data = {k: z["data"][k][a0:a1] for k in z["data"].keys()}
    obs, _ = env.reset(options={"instance_seed": 7, "index": e})
    seen = [obs]
    for j in range(a1 - a0 - 1):
        obs, r, term, trunc, info = env.step(data["action"][j])
        seen.append(obs)
    return data, {k: np.stack([o[k] for o in seen]) for k in seen[0]}, info


def _check_lowdim(env, data, got):
    """Every stored state of the episode, the manipulated objects' poses included, to 1 mm (and
    1 mrad, 1e-3 in the rot6d and quaternion entries); returns the largest errors."""
    err = {"ee_pos_m": np.abs(got["lowdim_ee_states"][:, :3] - data["lowdim_ee_states"][:, :3]).max(),
           "ee_rot6d_gripper": np.abs(got["lowdim_ee_states"][:, 3:] - data["lowdim_ee_states"][:, 3:]).max(),
           "joints_rad": np.abs(got["lowdim_joint_states"] - data["lowdim_joint_states"]).max()}
    assert err["ee_pos_m"] < 1e-3 and err["ee_rot6d_gripper"] < 1e-3 and err["joints_rad"] < 1e-3, err
    for nm in env.cfg.objects:
        k = f"lowdim_object_{nm}"
        d = np.abs(got[k] - data[k])
        err[f"{nm}_pos_m"], err[f"{nm}_quat"] = d[:, :3].max(), d[:, 3:].max()
        assert d[:, :3].max() < 1e-3 and d[:, 3:].max() < 1e-3, (nm, d.max(axis=0))
    return err


def _moved(env, data) -> list[str]:
    # the objects that move in the stored demo (a test that holds them still would prove nothing)
    return [nm for nm in env.cfg.objects if np.abs(np.diff(data[f"lowdim_object_{nm}"][:, :3], axis=0)).max() > 0.01]


@pytest.mark.parametrize("name", ["push-pick-place", "write-a"])
def test_replay_reproduces_the_stored_dataset(name, tmp_path):
    # low-dimensional: the stored actions replayed open-loop give the stored states and object
    # poses of every sample, pushes and grasps included (push-pick-place), and the stored success
    env = _env(name, render=False, terminate_on_success=False)
    z, ok = _synth(env.cfg, tmp_path / "run", render=False)
    ends = z["meta/episode_ends"][:]
    for e in range(2):
        data, got, info = _replay(env, z, e, ends)
        _check_lowdim(env, data, got)
        assert info["success"] == ok[e] is True
        if name == "push-pick-place":
            assert "box" in _moved(env, data)  # pushed, grasped, carried into the bowl
        else:  # the episode's writing error is the stored demo's, up to the 10 Hz path vs the full-rate one
            assert info["writing_error"] < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", EXAMPLES)
def test_replay_reproduces_the_stored_rendered_dataset(name, tmp_path):
    env = make_env(name, render=True, terminate_on_success=False)
    z, ok = _synth(env.cfg, tmp_path / "run", render=True)
    ends = z["meta/episode_ends"][:]
    keys = [f"rgb_{k}" for k in env.cfg.camera_keys]
    for e in range(2):
        data, got, info = _replay(env, z, e, ends)
        _check_lowdim(env, data, got)
        assert info["success"] == ok[e] is True
        if name != "write-a":
            assert _moved(env, data)
        # every frame of every camera, gripper transitions and moving objects included
        for k in keys:
            assert got[k].shape == data[k].shape
            ps = [_psnr(got[k][j], data[k][j]) for j in range(len(data[k]))]
            assert min(ps) >= 40.0, (k, int(np.argmin(ps)), min(ps))


# -- reference policies ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", EXAMPLES)
def test_expert_replay_succeeds_and_doing_nothing_fails(name):
    env = _env(name, render=False)
    ev = evaluate_policy(env, ExpertReplay(env), 2, 0)
    assert [e["success"] for e in ev["episodes"]] == [True, True]
    assert all(e["valid"] and not e.get("arm_collided") and e["ik_clips"] == 0 for e in ev["episodes"])
    ev = evaluate_policy(env, DoNothing(env), 1, 0)
    assert [e["success"] for e in ev["episodes"]] == [False]


@pytest.mark.slow
@pytest.mark.parametrize("name", EXAMPLES)
def test_expert_replay_succeeds_on_50_held_out_instances_and_doing_nothing_on_none(name):
    env = _env(name, render=False)
    ev = evaluate_policy(env, ExpertReplay(env), 50, 0)
    assert ev["summary"]["successes"] == 50, [e for e in ev["episodes"] if not e["success"]]
    ev = evaluate_policy(env, DoNothing(env), 50, 0)
    assert ev["summary"]["successes"] == 0


def test_noisy_replay_writes_worse_with_more_noise():
    env = _env("write-a", render=False)
    errs = []
    for noise in (0.0, 0.002, 0.006):
        ev = evaluate_policy(env, NoisyReplay(env, noise_m=noise, seed=1), 3, 0)
        errs.append(np.mean([e["writing_error"] for e in ev["episodes"]]))
    assert errs[0] < errs[1] < errs[2], errs


@pytest.mark.slow
def test_noisy_replay_degrades_monotonically():
    env = _env("push-pick-place", render=False)
    rates = []
    for noise in (0.0, 0.003, 0.006, 0.012):
        ev = evaluate_policy(env, NoisyReplay(env, noise_m=noise, seed=1), 30, 0)
        rates.append(ev["summary"]["success_rate"])
    assert rates[0] == 1.0 and all(a >= b for a, b in zip(rates, rates[1:])) and rates[-1] < 0.5, rates


def test_kinematic_objects_follow_the_datasets_model():
    env = _env("push-pick-place", render=False, objects="kinematic")
    r = rollout(env, ExpertReplay(env), seed=0)
    assert r["info"]["success"]


# -- fte policy-eval ------------------------------------------------------------------------------


def test_policy_eval_runs_a_module_callable_policy(tmp_path, capsys):
    from pathlib import Path

    from fte.cli import main

    pol = Path(__file__).parent / "_env_policies.py"
    out = tmp_path / "pe"
    rc = main(["policy-eval", "write-a", "--policy", f"{pol}:hold", "--episodes", "2", "--seed", "4",
               "--no-render", "--out", str(out), "--quiet"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    s = res["summary"]
    assert s["episodes"] == 2 and s["successes"] == 0 and s["success_ci95"] == [0.0, pytest.approx(0.6576, abs=1e-4)]
    assert res["seeds"] == [4, 5] and [e["instance_index"] for e in res["episodes"]] == [4, 5]
    assert res["n_obs_steps"] == 3 and res["n_action_steps"] == 2  # the callable's attributes
    assert all(e["writing_error"] == 1.0 for e in res["episodes"])  # nothing written
    assert (out / "report.html").read_text().count("<tr>") >= 10
    # a class SPEC, built with the environment and --policy-arg
    rc = main(["policy-eval", "write-a", "--policy", "fte.env.policies:NoisyReplay", "--policy-arg", "noise_m=0",
               "--episodes", "1", "--no-render", "--out", str(tmp_path / "pe2"), "--quiet"])
    assert rc == 0
    assert json.loads((tmp_path / "pe2" / "results.json").read_text())["summary"]["successes"] == 1


def test_policy_eval_bad_specs_are_one_line_errors(tmp_path, capsys):
    from fte.cli import main

    for spec, msg in (("nosuchmodule_xyz:f", "cannot import"), ("fte.env.policies:Nope", "has no attribute"),
                      ("justaname", "expected module:callable")):
        assert main(["policy-eval", "write-a", "--policy", spec, "--episodes", "1", "--no-render",
                     "--out", str(tmp_path / "x"), "--quiet"]) == 1
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_policy_eval_in_a_worker_process_matches_the_same_policy_in_process(tmp_path):
    """--policy-python runs the policy in another interpreter (here this one, as a real subprocess
    that imports no fte): the same episodes as in process, a class built from env_info, stdout
    prints kept off the protocol pipe."""
    import sys
    from pathlib import Path

    from fte.cli import main

    pol = Path(__file__).parent / "_env_policies.py"
    args = ["policy-eval", "write-a", "--episodes", "2", "--seed", "1", "--no-render", "--quiet"]
    assert main(args + ["--policy", f"{pol}:hold", "--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--policy", f"{pol}:hold", "--policy-python", sys.executable, "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in "ab")
    assert b["policy_python"] == sys.executable and (b["n_obs_steps"], b["n_action_steps"]) == (3, 2)
    for ea, eb in zip(a["episodes"], b["episodes"]):
        assert ea["steps"] == eb["steps"] and ea["writing_error"] == eb["writing_error"]
    assert main(args + ["--policy", f"{pol}:ChattyHold", "--policy-arg", "chunk=5", "--policy-python", sys.executable,
                        "--out", str(tmp_path / "c")]) == 0
    c = json.loads((tmp_path / "c" / "results.json").read_text())
    assert (c["n_obs_steps"], c["n_action_steps"]) == (2, 3) and c["summary"]["successes"] == 0


def test_policy_worker_failures_are_one_line_errors(tmp_path, capsys):
    import sys
    from pathlib import Path

    from fte.cli import main

    pol = Path(__file__).parent / "_env_policies.py"
    base = ["policy-eval", "write-a", "--episodes", "1", "--no-render", "--quiet", "--out", str(tmp_path / "x")]
    for extra, msg in (([f"{pol}:broken", "--policy-python", sys.executable], "this policy always fails"),
                       ([f"{pol}:nothing_here", "--policy-python", sys.executable], "nothing_here"),
                       ([f"{pol}:hold", "--policy-python", str(tmp_path / "no-python")], "no such interpreter"),
                       ([str(tmp_path / "m.ckpt"), "--policy-python", sys.executable], "m.ckpt")):
        assert main(base + ["--policy", *extra]) == 1
        err = capsys.readouterr().err
        assert msg in err, err
    assert not (tmp_path / "x").exists()


def test_wire_messages_round_trip_and_reject_garbage():
    import io

    from fte.env.workers._wire import read_message, text, write_message

    buf = io.BytesIO()
    a = np.arange(24, dtype=np.uint8).reshape(2, 3, 4)
    write_message(buf, {"op": "act", "obs/rgb_images_0": a, "x": np.float32(1.5)})
    buf.seek(0)
    m = read_message(buf)
    assert text(m["op"]) == "act" and m["obs/rgb_images_0"].dtype == np.uint8 and (m["obs/rgb_images_0"] == a).all()
    assert m["x"] == np.float32(1.5)
    with pytest.raises(EOFError):
        read_message(buf)
    with pytest.raises(ValueError, match="not the policy protocol"):
        read_message(io.BytesIO(b"hello world, a stray print\n"))


# -- checkpoint adapters (their packages are not installed here: the torch-free parts) -------------


def _adapter(name):
    from fte.env.checkpoints import _adapter as load_adapter

    return load_adapter(name)


#: The Spot fork's push_pick_place_task.yaml shape_meta.obs (cameras at a quarter of its 240x320).
_SPOT_SHAPE_META = {"images_0": {"shape": [3, 6, 8], "type": "rgb"}, "images_2": {"shape": [3, 6, 8], "type": "rgb"},
                    "joint_states": {"shape": [7], "type": "low_dim"}, "ee_states": {"shape": [10], "type": "low_dim"}}


def test_dp_checkpoint_observations_are_what_their_dataset_feeds_training():
    """fte's history -> the Spot fork's policy inputs, against SpotZarrImageDataset.__getitem__'s
    transform written out by hand: zarr rgb_K / lowdim_K under the yaml's K, uint8 (To, H, W, 3) ->
    float32 (To, 3, H, W) / 255, channels untouched (the env renders in the dataset's order),
    low-dim as float32; a larger image is area-averaged to shape_meta's size."""
    dp = _adapter("_dp_checkpoint")
    rng = np.random.default_rng(3)
    obs = {"rgb_images_0": rng.integers(0, 256, (2, 6, 8, 3), dtype=np.uint8),
           "rgb_images_1": rng.integers(0, 256, (2, 6, 8, 3), dtype=np.uint8),
           "rgb_images_2": rng.integers(0, 256, (2, 12, 16, 3), dtype=np.uint8),  # twice the checkpoint's size
           "lowdim_joint_states": rng.normal(size=(2, 7)), "lowdim_ee_states": rng.normal(size=(2, 10)).astype(np.float32),
           "lowdim_object_box": rng.normal(size=(2, 7))}
    src = dp.obs_sources(_SPOT_SHAPE_META, obs)
    assert src == {"images_0": "rgb_images_0", "images_2": "rgb_images_2", "joint_states": "lowdim_joint_states",
                   "ee_states": "lowdim_ee_states"}
    x = dp.policy_observation(obs, _SPOT_SHAPE_META, src)
    assert set(x) == set(_SPOT_SHAPE_META) and all(v.dtype == np.float32 for v in x.values())
    im = obs["rgb_images_0"]
    ref = np.stack([[im[t, :, :, c] / 255.0 for c in range(3)] for t in range(2)])  # (To, C, H, W)
    assert x["images_0"].shape == (2, 3, 6, 8) and np.abs(x["images_0"] - ref).max() < 1e-7
    assert x["images_0"][1, 0, 5, 7] == np.float32(im[1, 5, 7, 0]) / np.float32(255)  # blue first when BGR
    # 2x2 area average (INTER_AREA at an integer factor), rounded to uint8 before scaling
    big = obs["rgb_images_2"].astype(np.float64)
    blocks = big.reshape(2, 6, 2, 8, 2, 3).mean(axis=(2, 4))
    assert np.abs(x["images_2"] - np.moveaxis(blocks, -1, 1) / 255).max() <= 0.5 / 255 + 1e-7
    assert np.array_equal(x["joint_states"], obs["lowdim_joint_states"].astype(np.float32))
    assert np.array_equal(x["ee_states"], obs["lowdim_ee_states"])
    # the checkpoint trained on the other channel order: reversed
    y = dp.policy_observation(obs, _SPOT_SHAPE_META, src, flip_channels=True)
    assert np.array_equal(y["images_0"], x["images_0"][:, ::-1])
    # an explicit source, an exact key, and a clear error for what is missing
    assert dp.obs_sources({"cam": {"shape": [3, 6, 8], "type": "rgb"}, "lowdim_ee_states": {"shape": [10]}}, obs,
                          {"cam": "rgb_images_1"}) == {"cam": "rgb_images_1", "lowdim_ee_states": "lowdim_ee_states"}
    with pytest.raises(KeyError, match="images_2 .rgb, looked for rgb_images_2 or images_2"):
        dp.obs_sources(_SPOT_SHAPE_META, [k for k in obs if k != "rgb_images_2"])
    with pytest.raises(ValueError, match="lowdim_ee_states: expected .To, 10."):
        dp.policy_observation({**obs, "lowdim_ee_states": obs["lowdim_ee_states"][:, :9]}, _SPOT_SHAPE_META, src)


def test_checkpoint_specs_without_their_packages_are_one_line_errors(tmp_path, capsys):
    """A real .ckpt file / LeRobot folder, in process and in a worker (this interpreter: no torch,
    no diffusion_policy, no lerobot): one line that names what is missing and where."""
    import sys

    from fte.cli import main

    ckpt = tmp_path / "latest.ckpt"
    ckpt.write_bytes(b"not read")
    folder = tmp_path / "pretrained_model"
    folder.mkdir()
    (folder / "config.json").write_text('{"type": "diffusion"}')
    base = ["policy-eval", "write-a", "--episodes", "1", "--no-render", "--quiet", "--out", str(tmp_path / "x")]
    for spec, extra, msg in ((ckpt, [], "needs the diffusion_policy package"),
                             (ckpt, ["--policy-python", sys.executable], "diffusion_policy code in " + sys.executable),
                             (folder, [], "needs lerobot"),
                             (folder, ["--policy-python", sys.executable], "needs lerobot")):
        assert main(base + ["--policy", str(spec), *extra]) == 1
        err = capsys.readouterr().err.strip()
        assert msg in err and str(spec) in err and "\n" not in err, err
    assert not (tmp_path / "x").exists()


def test_lerobot_folder_observations_are_what_fte_exports_name():
    """fte's observation -> a LeRobot policy's input features named as fte's LeRobot export writes
    them (push-pick-place's meta/info.json: observation.state (10), .state.joint_position (7),
    .environment_state (7 per object), observation.images.<camera name> [3, H, W]), by hand:
    RGB (LeRobot's videos) from the environment's BGR, (3, H, W) float32 / 255."""
    from fte.env.remote import env_info

    lr = _adapter("_lerobot_folder")
    info = env_info(_env("push-pick-place", render=False))
    assert info["camera_names"] == {"images_0": "hand", "images_1": "front", "images_2": "frontleft_fisheye"}
    assert info["channel_order"] == "bgr" and len(info["object_names"]) == 7
    rng = np.random.default_rng(5)
    info["observation"] = {**info["observation"], "rgb_images_0": {"shape": [6, 8, 3]}, "rgb_images_2": {"shape": [6, 8, 3]}}
    feats = {"observation.state": {"type": "STATE", "shape": [10]},
             "observation.state.joint_position": {"type": "STATE", "shape": [7]},
             "observation.environment_state": {"type": "ENV", "shape": [49]},
             "observation.images.hand": {"type": "VISUAL", "shape": [3, 6, 8]},
             "observation.images.frontleft_fisheye": {"type": "VISUAL", "shape": [3, 6, 8]}}
    src = lr.feature_sources(feats, info)
    assert src["observation.images.hand"] == ["rgb_images_0"] and src["observation.state"] == ["lowdim_ee_states"]
    assert src["observation.images.frontleft_fisheye"] == ["rgb_images_2"]
    assert src["observation.environment_state"] == [f"lowdim_object_{n}" for n in info["object_names"]]
    obs = {k: rng.normal(size=v["shape"]).astype(np.float32) for k, v in info["observation"].items()
           if k.startswith("lowdim_")}
    obs["rgb_images_0"] = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    obs["rgb_images_2"] = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    x = lr.features_observation(obs, feats, src, to_rgb=True)
    bgr = obs["rgb_images_0"]
    ref = np.stack([bgr[:, :, 2], bgr[:, :, 1], bgr[:, :, 0]]) / 255.0  # R, G, B planes
    assert x["observation.images.hand"].shape == (3, 6, 8) and np.abs(x["observation.images.hand"] - ref).max() < 1e-7
    box = info["object_names"].index("box")
    assert np.array_equal(x["observation.environment_state"][7 * box:7 * box + 7], obs["lowdim_object_box"])
    assert np.array_equal(x["observation.state.joint_position"], obs["lowdim_joint_states"])
    with pytest.raises(KeyError, match="observation.images.wrist .looked for rgb_wrist"):
        lr.feature_sources({"observation.images.wrist": {"type": "VISUAL", "shape": [3, 6, 8]}}, info)
    with pytest.raises(ValueError, match="gives 10 values .lowdim_ee_states., the policy expects .12."):
        lr.features_observation(obs, {"observation.state": {"type": "STATE", "shape": [12]}},
                                {"observation.state": ["lowdim_ee_states"]}, to_rgb=True)


def test_an_example_task_leaves_no_temporary_folder_behind():
    """make_env("write-a") writes the example into a temporary folder; it goes with the process."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("from fte.env.instances import load_task; c = load_task('write-a'); "
            "print(c.base_dir); assert (c.base_dir / 'task.yaml').is_file()")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = Path(r.stdout.strip().splitlines()[-1])
    assert d.name.startswith("fte-env-write-a-") and not d.exists()
