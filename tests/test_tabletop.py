"""Virtual tabletop: geometry truth, occlusion, determinism, camera maths, card faces, layouts."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cardbot.cards import ALL_CODES
from cardbot.sim.tabletop import (CameraModel, CameraModelError, CardPlacement, FaceStyle, Lighting, Scene,
                                  SceneError, ShadowStyle, TableStyle, compute_truth, default_camera, draw_face,
                                  random_camera, random_scene, render)

DARK = TableStyle("plain", (30, 30, 30), (30, 30, 30), roughness=0.0)
FLAT = dict(table=DARK, lighting=Lighting(), shadow=ShadowStyle(length_per_mm=0.0))


def _bilinear(gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
    m = pts.astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(gray, m[..., 0], m[..., 1], cv2.INTER_LINEAR).ravel()


def _edge_offsets(rendering, card: CardPlacement, size=(63.0, 88.0)) -> np.ndarray:
    """Signed distance (px, along the outward normal) between where each card edge is drawn and
    where the truth's corners say it is, at points along all four edges away from the corners."""
    cam = rendering.camera
    gray = cv2.cvtColor(rendering.image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    corners = rendering.cards[0].corners_mm
    offsets = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        outward_mm = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)  # corners go clockwise
        for t in np.linspace(0.3, 0.7, 9):
            p_mm = a + t * (b - a)
            p_px = cam.table_to_image(p_mm[None])[0]
            q_px = cam.table_to_image((p_mm + outward_mm)[None])[0]
            n_px = (q_px - p_px) / np.linalg.norm(q_px - p_px)
            step = 0.05
            s = np.arange(-4.0, 4.0 + step / 2, step)  # px along the outward normal
            prof = _bilinear(gray, p_px + s[:, None] * n_px)
            paper, table = prof[:20].mean(), prof[-20:].mean()
            # the edge sits where a step with the same area (paper side) would: robust to the ramp's shape
            cover = np.clip((prof - table) / (paper - table), 0.0, 1.0)
            offsets.append(s[0] + np.trapezoid(cover, s))
    return np.array(offsets)


@pytest.mark.parametrize("camera", [
    CameraModel(1280, 720, 1200.0, 620.0, 0.0),
    CameraModel(1280, 720, 1150.0, 600.0, 24.0, 7.0, k1=-0.08, k2=0.01),
    CameraModel(640, 480, 420.0, 500.0, 12.0, -5.0, principal_offset_px=(6.0, -4.0), k1=0.04),
])
def test_drawn_card_edges_match_truth_to_subpixel(camera):
    card = CardPlacement("7c", (23.4, -11.7), 17.3)
    r = render(Scene((card,), **FLAT), camera, seed=0)
    off = _edge_offsets(r, card)
    assert np.abs(off).max() < 0.1, off  # px
    assert abs(np.median(off)) < 0.02


def test_corners_px_are_the_projection_of_corners_mm():
    cam = random_camera(11)
    scene = random_scene(11, n_cards=6, camera=cam)
    r = render(scene, cam, 11)
    for t in r.cards:
        np.testing.assert_allclose(t.corners_px, cam.table_to_image(t.corners_mm), atol=1e-9)
        np.testing.assert_allclose(t.center_mm, t.corners_mm.mean(axis=0), atol=1e-9)
        # TL is the upright card's top-left: for angle 0 it has the smallest x and the largest y
        upright = CardPlacement(t.code, t.center_mm, 0.0)
        assert upright.angle_deg == 0.0
    top_left = Scene((CardPlacement("As", (0, 0), 0.0),), **FLAT)
    t0 = render(top_left, cam.sharp()).cards[0]
    assert t0.corners_mm[0][0] < 0 and t0.corners_mm[0][1] > 0
    assert t0.corners_px[0][0] < t0.center_px[0] and t0.corners_px[0][1] < t0.center_px[1]


def test_overlap_truth_and_z_order():
    bottom, top = CardPlacement("Ks", (0.0, 0.0), 0.0), CardPlacement("Qh", (31.5, 0.0), 0.0)  # half over
    scene = Scene((bottom, top), **FLAT)
    cam = default_camera().sharp()
    r = render(scene, cam)
    tb, tt = r.cards
    assert tb.occluded and tb.covered_by == ("Qh",) and not tt.occluded and tt.covered_by == ()
    assert tb.visible_fraction == pytest.approx(0.5, abs=0.02)
    assert tt.visible_fraction == pytest.approx(1.0)
    assert r.truth("Qh") is tt and r.truth("Ks") is tb
    with pytest.raises(SceneError, match="not in this frame"):
        r.truth("2c")
    # the pixel inside the overlap shows the top card: Qh's red index sits over the Ks face there
    moved = scene.moved("Ks", (0.0, 0.0), 0.0)
    assert moved.codes == ("Qh", "Ks")
    r2 = render(moved, cam)
    assert r2.cards[0].occluded and r2.cards[0].covered_by == ("Ks",) and not r2.cards[1].occluded
    diff = np.abs(r.image_bgr.astype(int) - r2.image_bgr.astype(int)).sum(axis=2)
    ys, xs = np.nonzero(diff > 60)
    inside = cam.image_to_table(np.c_[xs, ys])
    # only the overlap region (x in [0, 31.5] mm) changed
    assert inside[:, 0].min() > -1.0 and inside[:, 0].max() < 32.5


def test_touching_cards_do_not_count_as_covering():
    a, b = CardPlacement("2d", (-31.5, 0.0), 0.0), CardPlacement("3d", (31.5, 0.0), 0.0)
    r = render(Scene((a, b), **FLAT), default_camera().sharp())
    assert not r.cards[0].occluded and r.cards[0].visible_fraction == pytest.approx(1.0)


def test_cut_card_at_the_image_edge():
    cam = default_camera().sharp()
    right_edge_mm = cam.image_to_table(np.array([[cam.width_px - 0.5, cam.height_px / 2]]))[0]
    card = CardPlacement("5s", (right_edge_mm[0], right_edge_mm[1]), 0.0)  # half out of the frame
    t = render(Scene((card,), **FLAT), cam).cards[0]
    assert t.cut and not t.occluded
    assert t.visible_fraction == pytest.approx(0.5, abs=0.03)


def test_render_returns_compute_truth():
    cam = random_camera(8)
    scene = random_scene(8, n_cards=7, layout="overlap", camera=cam)
    a, b = render(scene, cam, 1).cards, compute_truth(scene, cam)
    assert [t.code for t in a] == [t.code for t in b] == list(scene.codes)
    assert all(np.array_equal(x.corners_px, y.corners_px) and x.covered_by == y.covered_by for x, y in zip(a, b))


def test_render_is_deterministic_and_seeds_differ():
    cam = random_camera(5)
    s1, s2 = random_scene(5, camera=cam), random_scene(5, camera=cam)
    assert s1 == s2
    a, b = render(s1, cam, 3), render(s2, cam, 3)
    assert np.array_equal(a.image_bgr, b.image_bgr)
    assert random_scene(6, camera=cam) != s1
    c = render(s1, cam, 4)  # another render seed: other sensor noise, same geometry
    assert not np.array_equal(a.image_bgr, c.image_bgr)
    assert [t.corners_px.tolist() for t in a.cards] == [t.corners_px.tolist() for t in c.cards]


@pytest.mark.parametrize("seed", range(6))
def test_camera_round_trip(seed):
    cam = random_camera(seed, max_tilt_deg=30.0)
    rng = np.random.default_rng(seed)
    pts = rng.uniform((-300, -170), (300, 170), (200, 2))
    np.testing.assert_allclose(cam.image_to_table(cam.table_to_image(pts)), pts, atol=1e-6)
    px = rng.uniform((0, 0), (cam.width_px - 1, cam.height_px - 1), (200, 2))
    np.testing.assert_allclose(cam.table_to_image(cam.image_to_table(px)), px, atol=1e-6)
    # without distortion, table_to_image is exactly the homography
    h = cam.homography_table_to_image()
    q = np.c_[pts, np.ones(len(pts))] @ h.T
    plain = CameraModel(cam.width_px, cam.height_px, cam.focal_px, cam.height_mm, cam.tilt_deg, cam.yaw_deg,
                        cam.target_mm, cam.principal_offset_px)
    np.testing.assert_allclose(plain.table_to_image(pts), q[:, :2] / q[:, 2:], atol=1e-9)


def test_a_drawn_lens_never_folds_back_inside_the_frame():
    from cardbot.sim.camera_model import lens_folds

    # barrel distortion strong enough to turn back before the image corner
    folding = CameraModel(focal_px=700.0, k1=-0.1, k2=-0.05)
    assert lens_folds(folding) and not lens_folds(default_camera())
    assert not lens_folds(CameraModel(focal_px=700.0))  # no distortion at all
    # seed 700462 drew such a lens and its table canvas needed 2.3 GB; now it is refitted
    cam = random_camera(700462)
    assert not lens_folds(cam) and cam.k2 == 0.0
    ux, uy = cam.undistort_maps()
    assert -cam.width_px < ux.min() and ux.max() < 2 * cam.width_px
    assert -cam.height_px < uy.min() and uy.max() < 2 * cam.height_px
    np.testing.assert_allclose(cam.table_to_image(cam.image_to_table(np.array([[5.0, 5.0], [1270.0, 710.0]]))),
                               [[5.0, 5.0], [1270.0, 710.0]], atol=1e-6)


def test_camera_axes_and_default_framing():
    cam = default_camera()
    c, right, up = cam.table_to_image(np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]]))
    assert right[0] > c[0] + 50 and abs(right[1] - c[1]) < 1  # +x to the image's right
    assert up[1] < c[1] - 50  # +y to the image's top
    area = np.array([[-300, -170], [300, -170], [300, 170], [-300, 170]], float)
    px = cam.table_to_image(area)
    assert np.all(px > 0) and np.all(px < (cam.width_px - 1, cam.height_px - 1))
    assert 0.0 < cam.tilt_deg <= 30.0
    with pytest.raises(CameraModelError):
        CameraModel(tilt_deg=85.0)


@pytest.mark.parametrize("layout", ["scatter", "grid", "touching", "overlap"])
def test_random_scene_layouts_stay_in_frame(layout):
    cam = default_camera()
    occluded = touching = 0
    for seed in range(8):
        scene = random_scene(seed, layout=layout, camera=cam, cut_probability=0.0)
        assert 1 <= len(scene.cards) <= 20 and len(set(scene.codes)) == len(scene.codes)
        truth = compute_truth(scene, cam)  # the same truth render() returns, without the pixels
        assert not any(t.cut for t in truth)
        occluded += sum(t.occluded for t in truth)
        if layout in ("scatter", "grid"):
            assert occluded == 0
        if layout == "grid":
            assert all(abs(c.angle_deg) < 8 for c in scene.cards)
        touching += _touching_pairs(scene)
    if layout == "overlap":
        assert occluded > 0
    if layout == "touching":
        assert touching > 0


def _touching_pairs(scene: Scene) -> int:
    from cardbot.sim.scene import card_corners_mm
    grown = [card_corners_mm(c, (64.5, 89.5)).astype(np.float32) for c in scene.cards]
    exact = [card_corners_mm(c, scene.card_size_mm).astype(np.float32) for c in scene.cards]
    n = 0
    for i in range(len(grown)):
        for j in range(i + 1, len(grown)):
            if cv2.intersectConvexConvex(grown[i], grown[j])[0] > 0 and cv2.intersectConvexConvex(exact[i], exact[j])[0] < 0.03 * 63 * 88:
                n += 1
    return n


def test_cut_cards_appear_when_asked():
    cam = default_camera()
    cuts = 0
    for seed in range(6):
        scene = random_scene(seed, n_cards=4, camera=cam, cut_probability=1.0)
        truth = compute_truth(scene, cam)
        cuts += truth[-1].cut
        assert not any(t.cut for t in truth[:-1])
    assert cuts >= 5


def test_random_scene_n_cards_and_codes():
    s = random_scene(3, n_cards=20, layout="grid", cut_probability=0.0)
    assert len(s.cards) == 20
    s = random_scene(3, codes=("10h", "qs"), layout="scatter", cut_probability=0.0)
    assert s.codes == ("10h", "Qs")


def test_bad_input_raises_domain_errors():
    with pytest.raises(SceneError, match="bad card code"):
        CardPlacement("1x", (0, 0), 0)
    scene = Scene((CardPlacement("As", (0, 0), 0),))
    with pytest.raises(SceneError, match="not on the table"):
        scene.moved("Kd", (0, 0), 0)
    with pytest.raises(SceneError, match="layout"):
        random_scene(0, layout="spiral")
    with pytest.raises(SceneError, match="do not fit"):
        random_scene(0, n_cards=40, layout="scatter", area_mm=(200.0, 200.0), cut_probability=0.0)


def _ink(face: np.ndarray, paper) -> np.ndarray:
    return np.abs(face[..., :3].astype(int) - np.array(paper)).sum(axis=2) > 150


@pytest.mark.parametrize("rank", ["2", "3", "4", "5", "6", "7", "8", "9", "10"])
def test_pip_layouts_have_rank_many_pips(rank):
    style = FaceStyle()
    face = draw_face(rank + "s", style, px_per_mm=6.0)
    ink = _ink(face, style.paper_bgr).astype(np.uint8)
    s = 6.0
    centre = ink[int(12 * s) : int(76 * s), int(9.5 * s) : int(53.5 * s)]  # the pip area, clear of the indices
    n, _, stats, _ = cv2.connectedComponentsWithStats(centre)
    pips = sum(1 for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] > 200)
    assert pips == int(rank)


@pytest.mark.parametrize("code,red", [("Ah", True), ("9d", True), ("Qc", False), ("4s", False)])
def test_faces_have_suit_colours_indices_and_rounded_corners(code, red):
    style = FaceStyle(four_index=False)
    face = draw_face(code, style)
    b, g, r = (face[..., k].astype(int) for k in range(3))
    inkmask = _ink(face, style.paper_bgr)
    red_ink = inkmask & (r > g + 80)
    if red:
        assert red_ink.sum() > 0.8 * inkmask[:, : face.shape[1] // 5].sum() * 0.5
    else:
        index_region = inkmask[: face.shape[0] // 6, : face.shape[1] // 6]
        assert index_region.sum() > 100 and red_ink[: face.shape[0] // 6, : face.shape[1] // 6].sum() == 0
    h, w = inkmask.shape
    tl, br = inkmask[: h // 6, : w // 6].sum(), inkmask[-h // 6 :, -w // 6 :].sum()
    tr, bl = inkmask[: h // 6, -w // 6 :].sum(), inkmask[-h // 6 :, : w // 6].sum()
    assert tl > 100 and br > 100 and abs(tl - br) < 0.1 * tl  # the same index, turned
    assert tr < 0.2 * tl and bl < 0.2 * tl  # two-index deck
    assert face[0, 0, 3] == 0 and face[h // 2, 0, 3] == 255  # rounded corner, straight edge
    four = draw_face(code, FaceStyle(four_index=True))
    assert _ink(four, style.paper_bgr)[: h // 6, -w // 6 :].sum() > 0.8 * tl


def test_every_card_and_style_draws():
    from cardbot.sim.card_face import RANK_STYLES, SUIT_STYLES
    for i, code in enumerate(ALL_CODES):
        style = FaceStyle(rank_font=RANK_STYLES[i % len(RANK_STYLES)], suit_font=SUIT_STYLES[i % 2])
        face = draw_face(code, style, px_per_mm=2.0)
        assert face.shape == (176, 126, 4) and _ink(face, style.paper_bgr).mean() > 0.02


def test_virtual_tabletop_moves_cards_and_refreshes_noise():
    from cardbot.camera import VirtualTableSource
    table = VirtualTableSource("sim:4", 4, scene=random_scene(4, 5, "scatter"))
    first, second = table.read(), table.read()
    assert not np.array_equal(first.image_bgr, second.image_bgr)  # new sensor noise
    assert [t.code for t in first.truth.cards] == [t.code for t in second.truth.cards]
    code = table.scene.cards[0].code
    table.scene = table.scene.moved(code, (0.0, 0.0), 30.0)
    moved = table.read().truth.cards
    assert moved[-1].code == code and moved[-1].center_mm == (0.0, 0.0) and moved[-1].angle_deg == 30.0
    np.testing.assert_allclose(moved[-1].center_px, table.camera.table_to_image(np.zeros((1, 2)))[0])
    assert compute_truth(table.scene, table.camera)[-1].center_mm == (0.0, 0.0)
    with pytest.raises(SceneError):
        table.scene.moved("Xx", (0, 0), 0)


def test_shadows_fall_on_lower_cards_not_on_upper_ones():
    shadow = ShadowStyle(direction_deg=0.0, length_per_mm=4.0, softness_mm=0.5, strength=0.6)  # long, to the right
    cam = default_camera().sharp()
    base = dict(table=DARK, lighting=Lighting(), shadow=shadow, card_lift_mm=1.5)
    left, right = CardPlacement("2c", (-30.0, 0.0), 0.0), CardPlacement("3c", (30.0, 0.0), 0.0)  # 3 mm overlap
    probe = cam.table_to_image(np.array([[4.5, 15.0]]))[0]  # plain paper of the right card, 3 mm from the left card
    u, v = int(round(probe[0])), int(round(probe[1]))
    # left card on top: its shadow (6 mm to the right of its edge) darkens the right card below it
    under = render(Scene((right, left), **base), cam).image_bgr[v, u].astype(int)
    # right card on top: the left card's shadow would fall there, but the right card lies above it
    over = render(Scene((left, right), **base), cam).image_bgr[v, u].astype(int)
    alone = render(Scene((right,), **base), cam).image_bgr[v, u].astype(int)
    assert np.abs(over - alone).max() <= 2
    assert (alone - under).min() > 40


def test_close_up_cameras_get_fewer_cards_all_in_frame():
    for seed in range(4):
        cam = random_camera(seed, zoom_range=(2.5, 3.0), max_tilt_deg=35.0)
        scene = random_scene(seed, layout="random", camera=cam, cut_probability=0.0)
        truth = compute_truth(scene, cam)
        assert 1 <= len(truth) <= 8 and not any(t.cut for t in truth)
        assert min(cam.px_per_mm_at(t.center_mm) for t in truth) > 2.5  # cards fill more of the frame


def test_render_is_the_same_in_another_process():
    """Catches anything seeded from per-process state (such as Python's salted str hashes)."""
    import hashlib
    import subprocess
    import sys
    from pathlib import Path
    code = ("import hashlib; from cardbot.sim.tabletop import random_camera, random_scene, render; "
            "c = random_camera(9); r = render(random_scene(9, layout='random', camera=c), c, 9); "
            "print(hashlib.md5(r.image_bgr.tobytes()).hexdigest())")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(root), "PYTHONHASHSEED": "12345", "PATH": "/usr/bin:/bin"})
    cam = random_camera(9)
    here = hashlib.md5(render(random_scene(9, layout="random", camera=cam), cam, 9).image_bgr.tobytes()).hexdigest()
    assert out.stdout.strip() == here


def test_occluder_shadow_and_table_edge():
    cam = default_camera().sharp()
    grey = TableStyle("plain", (150, 150, 150), (150, 150, 150), roughness=0.0)
    # the half-plane x > 100 mm lies in a soft shadow of strength 0.5
    shaded = Scene((), table=grey, lighting=Lighting(occluder=(0.0, 100.0, 20.0, 0.5)))
    img = render(shaded, cam).image_bgr.astype(float)
    (ul, vl), (ur, vr) = np.round(cam.table_to_image(np.array([[-100.0, 0.0], [250.0, 0.0]]))).astype(int)
    assert img[vl, ul].mean() == pytest.approx(150, abs=2) and img[vr, ur].mean() == pytest.approx(75, abs=3)
    # the table top ends at x = 200 mm; beyond it lies the (dark) background
    edged = Scene((), table=TableStyle("plain", (150, 150, 150), (150, 150, 150), roughness=0.0,
                                       edge_mm=(-400.0, -300.0, 200.0, 300.0), background_bgr=(20, 20, 20)))
    img = render(edged, cam).image_bgr.astype(float)
    assert img[vl, ul].mean() == pytest.approx(150, abs=2) and img[vr, ur].mean() < 40


def test_table_canvas_disk_cache_gives_the_same_frame(isolated_home):
    """The bare table is kept in the data directory: a new process (here: a cleared memory cache)
    reads it back bit for bit, and a damaged file is rebuilt, not used."""
    import cardbot.sim.render as R

    cam, scene = default_camera(), random_scene(31, 3, "scatter")
    R._table_canvas.cache_clear()
    R._last_optics = None
    first = render(scene, cam, seed=2).image_bgr
    files = list((isolated_home / "cache" / "render").glob("table-*.png"))
    assert len(files) == 1
    R._table_canvas.cache_clear()
    R._last_optics = None
    np.testing.assert_array_equal(render(scene, cam, seed=2).image_bgr, first)
    files[0].write_bytes(b"not a png")
    R._table_canvas.cache_clear()
    R._last_optics = None
    np.testing.assert_array_equal(render(scene, cam, seed=2).image_bgr, first)
