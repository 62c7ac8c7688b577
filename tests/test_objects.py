"""Named objects in Gaussian scenes (fte.scene.objects).

References: numpy closed forms (R mu + t, R Sigma R^T), transform_scene of the object's Gaussians,
a per-point Python loop for the oriented box test.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.gaussians import GaussianScene
from fte.io.splat import read_ply, write_ply
from fte.scene.objects import (
    ObjectScene,
    SceneObject,
    as_rigid_pose,
    objects_from_boxes,
    objects_from_files,
    objects_from_labels,
    read_labels,
    select_box,
)
from fte.scene.transform import Sim3, transform_scene
from fte.sh import rotate_sh


def random_scene(n, rng, centre=(0.0, 0.0, 0.0), spread=0.05, degree=2):
    k = (degree + 1) ** 2
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return GaussianScene(
        means=(np.asarray(centre) + rng.uniform(-spread, spread, (n, 3))).astype(np.float32),
        quats_wxyz=q.astype(np.float32),
        scales=rng.uniform(0.001, 0.01, (n, 3)).astype(np.float32),
        opacities=rng.uniform(0.2, 1.0, n).astype(np.float32),
        sh=rng.normal(0, 0.5, (n, k, 3)).astype(np.float32),
    )


def pose(rotvec, t):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = t
    return m


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def two_objects(rng):
    bg = random_scene(300, rng, spread=0.5)
    cup = SceneObject("cup", random_scene(80, rng, spread=0.03), pose([0, 0, 0.3], [0.5, 0.1, 0.05]), "target")
    box = SceneObject("box", random_scene(50, rng, spread=0.02), pose([0.1, 0.2, -0.4], [0.6, -0.2, 0.02]))
    return ObjectScene(bg, (cup, box))


def _assert_same(a, b, atol=1e-5):
    np.testing.assert_allclose(a.means, b.means, atol=atol)
    np.testing.assert_allclose(a.covariances(), b.covariances(), atol=atol ** 2, rtol=1e-4)
    np.testing.assert_allclose(a.sh, b.sh, atol=1e-4)
    np.testing.assert_allclose(a.opacities, b.opacities, atol=1e-6)


def test_compose_moves_objects_like_transform_scene(two_objects):
    s = two_objects
    new = pose([0.2, -0.1, 1.0], [0.3, 0.25, 0.1])
    comp = s.compose({"cup": new})
    assert comp.n == s.n
    assert comp.label_names == ("cup", "box")
    cup_i, box_i = comp.label_names.index("cup"), comp.label_names.index("box")
    np.testing.assert_array_equal(comp.labels[:300], -1)
    got = comp.subset(comp.labels == cup_i)
    obj = s.get("cup").gaussians
    # reference 1: transform_scene of the object's Gaussians at the new pose
    ref = transform_scene(obj, Sim3(1.0, new[:3, :3], new[:3, 3]))
    _assert_same(got, ref)
    # reference 2: closed forms
    r, t = new[:3, :3], new[:3, 3]
    np.testing.assert_allclose(got.means, obj.means.astype(np.float64) @ r.T + t, atol=1e-5)
    np.testing.assert_allclose(got.covariances(), r @ obj.covariances() @ r.T, atol=1e-9)
    np.testing.assert_allclose(got.sh, rotate_sh(obj.sh.astype(np.float64), r), atol=1e-4)
    # the box stays at its capture pose
    b = comp.subset(comp.labels == box_i)
    bp = s.get("box").pose
    np.testing.assert_allclose(b.means, s.get("box").gaussians.means.astype(np.float64) @ bp[:3, :3].T + bp[:3, 3],
                               atol=1e-5)
    # background untouched
    np.testing.assert_array_equal(comp.means[:300], s.background.means)


def test_compose_selection_and_errors(two_objects):
    s = two_objects
    assert s.object_names == ("cup", "box") and s.movable_names == ("cup", "box")
    assert "cup" in s and s.get("box").name == "box"
    only = s.compose(include=["box"])
    assert only.label_names == ("box",) and only.n == 300 + 50
    ex = s.compose(exclude=("cup",), background=False)
    assert ex.n == 50 and np.all(ex.labels == 0)
    assert s.compose(include=[], background=False).n == 0
    with pytest.raises(FteError, match="unknown objects"):
        s.compose({"plate": np.eye(4)})
    with pytest.raises(FteError, match="unknown objects"):
        s.compose(exclude=("plate",))
    with pytest.raises(FteError):
        s.compose(include="cup")
    with pytest.raises(FteError, match="rigid"):
        s.compose({"cup": np.diag([2.0, 1.0, 1.0, 1.0])})
    with pytest.raises(FteError, match="no object"):
        s.get("plate")
    with pytest.raises(FteError, match="duplicate"):
        ObjectScene(s.background, (s.get("cup"), s.get("cup")))
    with pytest.raises(FteError, match="role"):
        SceneObject("x", s.background, role="decor")
    # background labels are kept, and an object of the same name merges with them
    bg = GaussianScene(**{f: getattr(s.background, f) for f in ("means", "quats_wxyz", "scales", "opacities", "sh")},
                       labels=np.zeros(300, np.int32), label_names=("table",))
    comp = ObjectScene(bg, s.objects).compose()
    assert comp.label_names == ("table", "cup", "box")
    assert np.bincount(comp.labels).tolist() == [300, 80, 50]


def test_placed_cache_and_pickle(two_objects):
    o = two_objects.get("cup")
    a = o.placed()
    assert a is o.placed() and not a.means.flags.writeable
    np.testing.assert_allclose(o.placed(o.pose).means, a.means)
    o2 = pickle.loads(pickle.dumps(o))
    np.testing.assert_array_equal(o2.placed().means, a.means)
    # identity pose: the cached copy does not freeze the object's own arrays
    ident = SceneObject("p", o.gaussians)
    ident.placed()
    assert o.gaussians.means.flags.writeable
    assert as_rigid_pose(Sim3(1.0, None, (1, 2, 3)))[0, 3] == 1


def test_select_box_rotated_matches_brute_force(rng):
    pts = rng.uniform(-0.12, 0.12, (400, 3))
    centre = np.array([0.03, -0.02, 0.01])
    size = np.array([0.2, 0.1, 0.15])
    rot = Rotation.from_euler("zyx", [35, 20, -10], degrees=True)
    axes = rot.as_matrix()
    expect = []
    for p in pts:                       # plain python reference
        d = p - centre
        inside = True
        for k in range(3):
            c = sum(d[i] * axes[i, k] for i in range(3))  # coordinate along box axis k
            inside &= abs(c) <= size[k] / 2
        expect.append(inside)
    expect = np.array(expect)
    assert 20 < expect.sum() < 380
    for r in (rot, axes, rot.as_quat()):
        np.testing.assert_array_equal(select_box(pts, centre, size, r), expect)
    scene = random_scene(400, rng, spread=0.2)
    scene = GaussianScene(pts.astype(np.float32), scene.quats_wxyz, scene.scales, scene.opacities, scene.sh)
    np.testing.assert_array_equal(select_box(scene, centre, size, rot), expect)
    assert select_box(pts, centre, size).sum() != expect.sum()
    with pytest.raises(FteError):
        select_box(pts, centre, (0.1, -0.1, 0.1))
    with pytest.raises(FteError):
        select_box(pts, centre, size, np.eye(2))


def _labelled_scene(rng):
    parts = [random_scene(200, rng, spread=0.4), random_scene(60, rng, (0.5, 0.0, 0.05), 0.03),
             random_scene(40, rng, (0.3, 0.2, 0.03), 0.02)]
    labels = np.concatenate([np.full(200, -1), np.full(60, 4), np.full(40, 7)])
    order = rng.permutation(300)
    scene = GaussianScene.concat(parts).subset(order)
    return scene, labels[order]


def test_objects_from_labels_default_frames_and_round_trip(rng, tmp_path):
    scene, labels = _labelled_scene(rng)
    names = {4: "mug", 7: "block"}
    os_ = objects_from_labels(scene, labels, names)
    assert os_.object_names == ("mug", "block") and os_.background.n == 200
    np.testing.assert_array_equal(np.sort(os_.background.means, axis=0), np.sort(scene.means[labels == -1], axis=0))
    for k, nm in names.items():
        sub = scene.means[labels == k].astype(np.float64)
        expect = (sub[:, 0].mean(), sub[:, 1].mean(), np.quantile(sub[:, 2], 0.01))
        o = os_.get(nm)
        np.testing.assert_allclose(o.pose[:3, 3], expect, atol=1e-6)
        np.testing.assert_allclose(o.pose[:3, :3], np.eye(3))
        assert o.role == "manipulated"
        assert abs(np.quantile(o.gaussians.means[:, 2], 0.01)) < 1e-6   # bottom at the frame origin
    # composing at the capture poses gives the original Gaussians back (in another order)
    comp = os_.compose()
    for k, nm in names.items():
        got = comp.subset(comp.labels == comp.label_names.index(nm))
        _assert_same(got, scene.subset(labels == k))
    # ... and a composed scene splits back by its own labels
    back = objects_from_labels(comp)
    assert back.object_names == ("mug", "block")
    _assert_same(back.compose(), comp)
    # label files
    np.save(tmp_path / "l.npy", labels)
    (tmp_path / "l.txt").write_text("\n".join(str(int(v)) for v in labels) + "\n")
    for f in ("l.npy", "l.txt"):
        s2 = objects_from_labels(scene, tmp_path / f, names)
        np.testing.assert_allclose(s2.get("mug").pose, os_.get("mug").pose)
    np.testing.assert_array_equal(read_labels(tmp_path / "l.txt", 300), labels)
    (tmp_path / "short.txt").write_text("1\n2\n")
    with pytest.raises(FteError, match="2 labels"):
        objects_from_labels(scene, tmp_path / "short.txt", names)
    (tmp_path / "bad.txt").write_text("1.5\n" * 300)
    with pytest.raises(FteError, match="integers"):
        read_labels(tmp_path / "bad.txt")
    with pytest.raises(FteError):
        read_labels(tmp_path / "l.csv")
    with pytest.raises(FteError, match="share"):
        objects_from_labels(scene, labels, {4: "a", 7: "a"})


def test_objects_from_labels_given_poses(rng):
    scene, labels = _labelled_scene(rng)
    p = pose([0, 0, 0.5], [0.5, 0.0, 0.0])
    os_ = objects_from_labels(scene, labels, {4: "mug"}, {"mug": p}, roles="target")
    o = os_.get("mug")
    assert o.role == "target" and os_.background.n == 240
    np.testing.assert_allclose(o.pose, p)
    # the object's Gaussians are the world ones seen from its frame
    w = scene.means[labels == 4].astype(np.float64)
    np.testing.assert_allclose(o.gaussians.means, (w - p[:3, 3]) @ p[:3, :3], atol=1e-6)
    # moving it by a delta moves its world Gaussians by that delta
    delta = pose([0.0, 0.0, -0.3], [0.02, 0.05, 0.0])
    moved = os_.compose({"mug": delta @ p})
    m = moved.means[moved.labels == 0].astype(np.float64)
    np.testing.assert_allclose(m, w @ delta[:3, :3].T + delta[:3, 3], atol=1e-5)


def test_objects_from_boxes(rng):
    scene, labels = _labelled_scene(rng)
    boxes = {"mug": ((0.5, 0.0, 0.05), (0.07, 0.07, 0.07)),
             "block": ((0.3, 0.2, 0.03), (0.05, 0.05, 0.05), Rotation.from_euler("z", 10, degrees=True))}
    os_ = objects_from_boxes(scene, boxes)
    in_mug = select_box(scene, *boxes["mug"])
    in_block = select_box(scene, *boxes["block"]) & ~in_mug
    assert os_.get("mug").n == in_mug.sum() >= 60
    assert os_.get("block").n == in_block.sum() >= 40
    assert os_.background.n == scene.n - in_mug.sum() - in_block.sum()
    comp = os_.compose()
    _assert_same(comp.subset(comp.labels == 0), scene.subset(in_mug))
    # overlapping boxes: the first one wins
    ov = objects_from_boxes(scene, {"a": ((0.5, 0, 0.05), (1, 1, 1)), "b": boxes["mug"]})
    assert ov.get("b").n == 0 and ov.get("a").n == select_box(scene, (0.5, 0, 0.05), (1, 1, 1)).sum()
    with pytest.raises(FteError):
        objects_from_boxes(scene, {"a": ((0, 0, 0),)})


def test_objects_from_files(rng, tmp_path):
    bg = random_scene(100, rng, spread=0.5, degree=1)
    mug = random_scene(40, rng, spread=0.03, degree=1)
    write_ply(tmp_path / "bg.ply", bg)
    write_ply(tmp_path / "mug.ply", mug)
    p = pose([0.3, 0.0, 0.2], [0.4, 0.1, 0.05])
    os_ = objects_from_files(tmp_path / "bg.ply", {"mug": tmp_path / "mug.ply"}, {"mug": p},
                             roles={"mug": "obstacle"}, movable={"mug": False})
    assert os_.background.n == 100 and os_.get("mug").role == "obstacle" and os_.movable_names == ()
    mug_read = read_ply(tmp_path / "mug.ply")
    comp = os_.compose()
    _assert_same(comp.subset(comp.labels == 0), transform_scene(mug_read, Sim3(1.0, p[:3, :3], p[:3, 3])))
    np.testing.assert_allclose(comp.means[comp.labels == -1], bg.means, atol=1e-7)
    only = objects_from_files(None, {"mug": tmp_path / "mug.ply"})
    assert only.background.n == 0 and only.compose().n == 40
    np.testing.assert_allclose(only.get("mug").pose, np.eye(4))
    with pytest.raises(FteError):
        objects_from_files(None, {"mug": tmp_path / "mug.ply"}, {"plate": np.eye(4)})


def test_density_field_layers_follow_objects(two_objects):
    density = pytest.importorskip("fte.scene.density")
    s = two_objects
    new = pose([0.0, 0.0, 0.8], [0.45, 0.0, 0.1])
    field = s.density_field({"cup": new})
    assert set(field.names) == {"static", "cup", "box"}
    comp = s.compose({"cup": new})
    ref = density.build_density_index(comp)
    pts = comp.means[comp.labels >= 0][::5].astype(np.float64) + 0.002
    want = density.density(ref, pts)
    assert want.min() > 0
    np.testing.assert_allclose(field.density(pts), want, rtol=1e-5, atol=1e-9)
    # moving the cup later is a pose change of its layer
    back = field.with_pose("cup", s.get("cup").pose)
    ref0 = density.build_density_index(s.compose())
    np.testing.assert_allclose(back.density(pts), density.density(ref0, pts), rtol=1e-5, atol=1e-9)
