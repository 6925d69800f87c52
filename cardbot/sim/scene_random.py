"""Random scenes: card layouts and table, light, deck and clutter drawn continuously from a seed."""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from cardbot.cards import ALL_CODES, parse_code
from cardbot.sim.camera_model import CameraModel, default_camera
from cardbot.sim.card_face import RANK_STYLES, SUIT_STYLES, FaceStyle
from cardbot.sim.truth import compute_truth
from cardbot.sim.scene import (CardPlacement, Distractor, GlareSpot, Lighting, Scene, SceneError, ShadowStyle,
                               card_corners_mm, inside_card)
from cardbot.sim.textures import PATTERN_KINDS, TableStyle

LAYOUTS = ("scatter", "grid", "touching", "overlap")
# heavier layouts outside the detector's targets (stress tests); "random" never picks them
STRESS_LAYOUTS = ("pile",)
# share of a card's area the others may cover: each one (touching, pile) or all together (overlap)
OVERLAP_LIMIT = {"touching": 0.03, "overlap": 0.20, "pile": 0.45}


def _bgr_from_hsv(h: float, s: float, v: float) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1)))
    return (int(b * 255), int(g * 255), int(r * 255))


def random_table(rng: np.random.Generator) -> TableStyle:
    kind = str(rng.choice(["plain", "wood", "cloth", "felt", "pattern"], p=[0.25, 0.3, 0.13, 0.15, 0.17]))
    seed = int(rng.integers(0, 2**31))
    angle = float(rng.choice([0.0, 90.0]) + rng.normal(0, 4))
    if kind == "wood":
        light = rng.uniform(0.22, 0.9)
        c1 = _bgr_from_hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.7), light)
        c2 = _bgr_from_hsv(rng.uniform(0.04, 0.09), rng.uniform(0.5, 0.85), light * rng.uniform(0.45, 0.75))
        return TableStyle("wood", c1, c2, float(rng.choice([rng.uniform(70, 200), 1000.0])), angle,
                          float(rng.uniform(0.6, 1.4)), seed=seed)
    if kind == "plain":
        sat = rng.uniform(0, 0.15) if rng.random() < 0.7 else rng.uniform(0.15, 0.6)
        v = rng.choice([rng.uniform(0.75, 0.97), rng.uniform(0.1, 0.75)])
        c = _bgr_from_hsv(rng.uniform(0, 1), sat, v)
        return TableStyle("plain", c, c, 100.0, angle, float(rng.uniform(0.5, 1.5)), seed=seed)
    if kind in ("cloth", "felt"):
        hue = rng.choice([rng.uniform(0.25, 0.45), rng.uniform(0, 1)])  # green is the classic card cloth
        c = _bgr_from_hsv(hue, rng.uniform(0.15, 0.85), rng.uniform(0.12, 0.75))
        return TableStyle(kind, c, c, 100.0, angle, float(rng.uniform(0.6, 1.6)), seed=seed)
    c1 = _bgr_from_hsv(rng.uniform(0, 1), rng.uniform(0.1, 0.8), rng.uniform(0.35, 0.95))
    c2 = _bgr_from_hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.8), rng.uniform(0.05, 0.9))
    pattern = str(rng.choice(PATTERN_KINDS))
    pattern_angle = float(rng.choice([0.0, 90.0]) + rng.normal(0, 12))  # near-square keeps the texture small
    return TableStyle("pattern", c1, c2, float(rng.uniform(20, 160)), pattern_angle,
                      float(rng.uniform(0.5, 1.5)), pattern, seed)


def random_deck(rng: np.random.Generator) -> FaceStyle:
    index_h = float(rng.uniform(5.8, 9.0))
    paper = np.clip(rng.uniform(233, 252) + rng.normal(0, 3, 3), 0, 255)
    return FaceStyle(
        rank_font=str(rng.choice(RANK_STYLES)), suit_font=str(rng.choice(SUIT_STYLES)),
        four_index=bool(rng.random() < 0.3), index_height_mm=index_h,
        index_inset_mm=(float(rng.uniform(4.2, 5.2) + (index_h - 7) * 0.15), float(rng.uniform(2.8, 4.2))),
        pip_scale=float(rng.uniform(0.85, 1.12)),
        paper_bgr=tuple(int(v) for v in paper),
        red_bgr=(int(rng.uniform(20, 55)), int(rng.uniform(15, 45)), int(rng.uniform(165, 215))),
        black_bgr=tuple(int(rng.uniform(12, 45)) for _ in range(3)),
        corner_radius_mm=float(rng.uniform(2.6, 4.0)), court_seed=int(rng.integers(0, 1000)))


def random_lighting(rng: np.random.Generator) -> Lighting:
    warm = rng.normal(0, 0.05)  # warm (tungsten) to cool (daylight, shade) white balance
    tint = (1 - warm + rng.normal(0, 0.015), 1 + rng.normal(0, 0.015), 1 + warm + rng.normal(0, 0.015))
    occluder = (0.0, 0.0, 60.0, 0.0)
    if rng.random() < 0.2:  # someone or something stands between the light and part of the table
        occluder = (float(rng.uniform(0, 360)), float(rng.uniform(50, 300)), float(rng.uniform(25, 120)),
                    float(rng.uniform(0.15, 0.5)))
    return Lighting(float(np.clip(rng.normal(1.0, 0.13), 0.6, 1.3)), tuple(float(t) for t in tint),
                    (float(rng.normal(0, 0.06)), float(rng.normal(0, 0.06))), float(rng.uniform(0, 0.35)), occluder)


def random_shadow(rng: np.random.Generator) -> ShadowStyle:
    length = 0.0 if rng.random() < 0.1 else float(rng.uniform(0.25, 1.6))
    return ShadowStyle(float(rng.uniform(0, 360)), length, float(rng.uniform(0.4, 2.5)), float(rng.uniform(0.15, 0.5)))


@dataclass(frozen=True)
class _Region:
    """Where cards may lie: inside the task area's box and the camera's view (the view's outline
    on the table is not convex under barrel distortion, so it is kept as a general polygon)."""

    view: np.ndarray  # (M, 1, 2) float32 contour of the view on the table, mm
    lo: np.ndarray  # (2,) lower-left of the usable box, mm
    hi: np.ndarray  # (2,) upper-right
    area_mm2: float

    def contains(self, points: np.ndarray) -> bool:
        pts = np.asarray(points, float).reshape(-1, 2)
        if np.any(pts < self.lo) or np.any(pts > self.hi):
            return False
        return bool(np.all(_in_polygon(self.view.reshape(-1, 2), pts)))


def _in_polygon(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N,) bool: even-odd ray casting of points (N, 2) against a simple polygon (M, 2)."""
    a = poly.astype(np.float64)
    b = np.concatenate([a[1:], a[:1]])  # (M, 2) edges a -> b
    x, y = pts[:, 0:1], pts[:, 1:2]  # (N, 1)
    crosses = (a[:, 1] > y) != (b[:, 1] > y)  # (N, M)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.sum(crosses & (x < x_at), axis=1) % 2) == 1


def _region(camera: CameraModel, area_mm, margin_px: float = 4.0) -> _Region:
    foot = camera.footprint_mm(margin_px)
    ax, ay = area_mm[0] / 2, area_mm[1] / 2
    lo = np.maximum(foot.min(axis=0), (-ax, -ay))
    hi = np.minimum(foot.max(axis=0), (ax, ay))
    if np.any(hi - lo < 20.0):
        raise SceneError("the camera does not see the task area; aim it at the table centre")
    view = foot.astype(np.float32).reshape(-1, 1, 2)
    # usable area: the box's share inside the view, on a 10 mm grid
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], 10.0), np.arange(lo[1], hi[1], 10.0))
    area = float(np.mean(_in_polygon(foot, np.column_stack([gx.ravel(), gy.ravel()])))) * float(np.prod(hi - lo))
    return _Region(view, lo, hi, area)


def _inside(region: _Region, corners: np.ndarray) -> bool:
    """Whether a card with these corners lies inside the region (its edges sampled, not just corners)."""
    c = np.asarray(corners, float)  # (4, 2)
    edge = (c[None] + (c[[1, 2, 3, 0]] - c)[None] * _EDGE_T[:, None, None]).reshape(-1, 2)  # (32, 2)
    return region.contains(edge)


_EDGE_T = np.linspace(0.0, 1.0, 8, endpoint=False)


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    area, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    return float(area)


def _grown(card: CardPlacement, size, gap: float) -> np.ndarray:
    return card_corners_mm(card, (size[0] + 2 * gap, size[1] + 2 * gap))


def _angle(rng) -> float:
    u = rng.random()
    if u < 0.5:
        return float(rng.normal(0, 8))
    if u < 0.75:
        return float(rng.choice([90.0, 180.0, -90.0]) + rng.normal(0, 8))
    return float(rng.uniform(-180, 180))


def _scatter(rng, codes, size, region, gap=3.0) -> list[CardPlacement] | None:
    lo, hi = region.lo, region.hi
    placed: list[CardPlacement] = []
    placed_corners: list[np.ndarray] = []
    for code in codes:
        for _ in range(150):
            card = CardPlacement(code, tuple(rng.uniform(lo, hi)), _angle(rng))
            corners = card_corners_mm(card, size)
            if _inside(region, corners) and all(_overlap(_grown(card, size, gap), o) == 0 for o in placed_corners):
                placed.append(card)
                placed_corners.append(corners)
                break
        else:
            return None
    return placed


def _grid(rng, codes, size, region, loose: bool = False) -> list[CardPlacement] | None:
    """Rows and columns as a tidy user lays them; loose: jittered and turned, still not overlapping."""
    lo, hi = region.lo + 4, region.hi - 4
    n = len(codes)
    span = hi - lo
    for _ in range(60):
        gx, gy = rng.uniform(3, 30), rng.uniform(3, 30)
        max_cols = int((span[0] + gx) // (size[0] + gx))
        max_rows = int((span[1] + gy) // (size[1] + gy))
        if max_cols < 1 or max_rows < 1 or max_cols * max_rows < n:
            continue
        cols = int(rng.integers(math.ceil(n / max_rows), min(max_cols, n) + 1))
        rows = math.ceil(n / cols)
        width, height = cols * size[0] + (cols - 1) * gx, rows * size[1] + (rows - 1) * gy
        x0 = lo[0] + rng.uniform(0, span[0] - width) + size[0] / 2
        y0 = hi[1] - rng.uniform(0, span[1] - height) - size[1] / 2
        cards = []
        jitter, turn = (min(gx, gy) / 3, min(6.0, 40.0 * min(gx, gy) / size[1])) if loose else (1.2, 1.5)
        for i, code in enumerate(codes):
            r, c = divmod(i, cols)
            centre = (x0 + c * (size[0] + gx) + rng.normal(0, jitter), y0 - r * (size[1] + gy) + rng.normal(0, jitter))
            cards.append(CardPlacement(code, centre, float(rng.normal(0, turn) + (180.0 if loose and rng.random() < 0.3 else 0.0))))
        if not all(_inside(region, card_corners_mm(c, size)) for c in cards):
            continue
        if loose and any(_overlap(card_corners_mm(a, size), card_corners_mm(b, size)) > 0
                         for k, a in enumerate(cards) for b in cards[k + 1 :]):
            continue
        return cards
    return None


def _neighbour(rng, base: CardPlacement, code: str, size, layout: str) -> CardPlacement:
    """A card put down next to base: edge to edge (touching), slightly over it (overlap: a
    strip of up to about a fifth of it) or well over it (pile)."""
    w, h = size
    axis = rng.random() < 0.6  # along the card's width more often: a row or a fan
    if layout in ("overlap", "pile"):
        lo, hi = (0.3, 0.85) if layout == "pile" else (0.8, 0.97)
        step = (w * rng.uniform(lo, hi), 0.0) if axis else (0.0, -h * rng.uniform(lo, hi))
        dangle = rng.normal(0, 6)
    else:
        step = (w + rng.uniform(-0.4, 0.6), 0.0) if axis else (0.0, -(h + rng.uniform(-0.4, 0.6)))
        dangle = rng.normal(0, 0.8)
    sign = 1.0 if rng.random() < 0.7 else -1.0
    a = math.radians(base.angle_deg)
    dx, dy = sign * step[0], sign * step[1]
    centre = (base.center_mm[0] + dx * math.cos(a) - dy * math.sin(a), base.center_mm[1] + dx * math.sin(a) + dy * math.cos(a))
    return CardPlacement(code, centre, base.angle_deg + dangle)


def _clustered(rng, codes, size, region, layout: str) -> list[CardPlacement] | None:
    placed: list[CardPlacement] = []
    placed_corners: list[np.ndarray] = []
    covered: list[float] = []  # mm^2 of each placed card covered by the cards put on it later
    lo, hi = region.lo, region.hi
    for code in codes:
        for _ in range(300):
            if placed and rng.random() < 0.8:
                card = _neighbour(rng, placed[int(rng.integers(len(placed)))], code, size, layout)
            else:
                card = CardPlacement(code, tuple(rng.uniform(lo, hi)), _angle(rng))
            corners = card_corners_mm(card, size)
            if not _inside(region, corners):
                continue
            limit = OVERLAP_LIMIT[layout] * size[0] * size[1]
            over = [_overlap(corners, o) for o in placed_corners]  # the new card lies on top
            # overlap: what all the cards on top of a card cover of it (summed) stays under the
            # limit; touching and pile limit each pair (in a pile a card may be mostly hidden)
            fits = (all(c + a <= limit for c, a in zip(covered, over)) if layout == "overlap"
                    else all(a <= limit for a in over))
            if fits:
                placed.append(card)
                placed_corners.append(corners)
                covered = [c + a for c, a in zip(covered, over)] + [0.0]
                break
        else:
            return None
    return placed


def _place_cut_card(rng, scene: Scene, camera: CameraModel, code: str, allow_overlap: bool) -> Scene | None:
    """Append a card that lies across the image edge (truth says cut), clear of the others
    unless allow_overlap (then it lies on top of them)."""
    foot = camera.footprint_mm(0.0)
    for _ in range(60):
        edge_pt = foot[int(rng.integers(len(foot)))]
        inward = -edge_pt / max(np.linalg.norm(edge_pt), 1e-6)
        centre = edge_pt + inward * rng.uniform(-15, 30)
        card = CardPlacement(code, tuple(centre), _angle(rng))
        if not allow_overlap and any(_overlap(card_corners_mm(card, scene.card_size_mm), card_corners_mm(o, scene.card_size_mm)) > 0
                                     for o in scene.cards):
            continue
        trial = scene.with_cards(scene.cards + (card,))
        t = compute_truth(trial, camera, grid_step_mm=3.0)[-1]
        if t.cut and t.visible_fraction >= 0.25:
            return trial
    return None


def _distractors(rng, scene: Scene, region: _Region) -> tuple[Distractor, ...]:
    n = int(rng.choice([0, 1, 2, 3], p=[0.4, 0.3, 0.2, 0.1]))
    lo, hi = region.lo - 40, region.hi + 40
    out = []
    for _ in range(n):
        kind = str(rng.choice(["coin", "pen", "die", "note", "eraser"], p=[0.35, 0.25, 0.15, 0.12, 0.13]))
        if kind == "coin":
            d = float(rng.uniform(16, 30))
            size, col = (d, d), _bgr_from_hsv(rng.uniform(0.08, 0.15), rng.uniform(0.1, 0.6), rng.uniform(0.55, 0.9))
        elif kind == "pen":
            size, col = (float(rng.uniform(120, 150)), float(rng.uniform(7, 11))), _bgr_from_hsv(rng.uniform(0, 1), rng.uniform(0.2, 0.9), rng.uniform(0.15, 0.8))
        elif kind == "die":
            s = float(rng.uniform(12, 19))
            size, col = (s, s), tuple(int(c) for c in rng.choice([[235, 235, 235], [40, 40, 200], [30, 30, 30], [160, 90, 30]]))
        elif kind == "note":
            s = float(rng.uniform(50, 76))
            size, col = (s, s), _bgr_from_hsv(rng.choice([0.15, 0.9, 0.55, 0.3]), rng.uniform(0.3, 0.6), 0.95)
        else:
            size, col = (float(rng.uniform(40, 60)), float(rng.uniform(16, 22))), (200, 200, 230)
        for _ in range(60):
            dist = Distractor(kind, tuple(rng.uniform(lo, hi)), float(rng.uniform(0, 360)), size, col, int(rng.integers(1, 7)))
            ring = np.array(dist.center_mm) + dist.radius_mm() * np.c_[np.cos(np.linspace(0, 6.3, 24)), np.sin(np.linspace(0, 6.3, 24))]
            edge = scene.table.edge_mm
            if edge is not None and (ring.min(axis=0) < edge[:2]).any() or edge is not None and (ring.max(axis=0) > edge[2:]).any():
                continue  # things lie on the table top, not beyond its edge
            probe = np.vstack([ring, [dist.center_mm]])
            if not any(inside_card(c, scene.card_size_mm, probe, 0.0).any() or _overlap(card_corners_mm(c, scene.card_size_mm), ring) > 0
                       for c in scene.cards):
                out.append(dist)
                break
    return tuple(out)


def random_scene(seed: int, n_cards: int | None = None, layout: str = "scatter", camera: CameraModel | None = None,
                 area_mm: tuple[float, float] = (600.0, 340.0), codes: tuple[str, ...] | None = None,
                 cut_probability: float = 0.08, card_size_mm: tuple[float, float] = (63.0, 88.0),
                 distinct: bool = True) -> Scene:
    """A scene drawn from the seed (deterministic). layout: scatter (no overlap), grid (tidy rows and
    columns), touching (edges in contact), overlap (cards slightly over others: at most 20 % of a
    card covered by all the others together), pile (any one other card may cover up to 45 % of a
    card: a stress test, not a target of the detector), or random (one of the first four).
    Cards lie inside camera's view (default_camera() if None) and the task area, except that with
    cut_probability the last card lies across the image edge (its truth says cut). Crowded scatters
    fall back to a loose grid; meta records the layout asked for."""
    if layout not in LAYOUTS + STRESS_LAYOUTS + ("random",):
        raise SceneError(f"unknown layout {layout!r}; use one of {', '.join(LAYOUTS + STRESS_LAYOUTS)} or random")
    rng = np.random.default_rng([int(seed), 0x5CE7E])
    camera = camera or default_camera()
    if layout == "random":
        layout = str(rng.choice(LAYOUTS))
    if codes is not None:
        codes = tuple(parse_code(c).code for c in codes)
        n_cards = len(codes)
    region = _region(camera, area_mm)
    auto_count = n_cards is None
    if n_cards is None:
        n_cards = int(rng.integers(2, 21) if layout == "grid" else rng.choice(np.arange(1, 21), p=_count_weights()))
        n_cards = min(n_cards, _capacity(region, card_size_mm, layout))  # a close camera sees few cards
    if not 0 <= n_cards <= 52 * (1 if distinct else 4):
        raise SceneError(f"n_cards = {n_cards} is out of range; use 0..52 distinct cards")
    if codes is None:
        codes = tuple(str(c) for c in rng.choice(ALL_CODES, n_cards, replace=not distinct))
    cut = n_cards > 0 and rng.random() < cut_probability
    main_codes = codes[:-1] if cut else codes  # the last card is the one across the image edge
    size = card_size_mm
    while True:
        try:
            cards = _layout(rng, layout, main_codes, size, region)
            break
        except SceneError:
            if not auto_count or len(main_codes) <= 1:
                raise
            main_codes = main_codes[:-1]  # a drawn count may be too many for a close camera's view
            codes = main_codes + codes[-1:] if cut else main_codes
    table = random_table(rng)
    if rng.random() < 0.3:  # the table top ends somewhere beyond the task area (seen only by wide views)
        ax, ay = area_mm[0] / 2, area_mm[1] / 2
        reach = rng.uniform(15.0, 160.0, 4)
        dark = _bgr_from_hsv(rng.uniform(0, 1), rng.uniform(0, 0.4), rng.uniform(0.05, 0.35))
        table = replace(table, edge_mm=(float(-ax - reach[0]), float(-ay - reach[1]), float(ax + reach[2]), float(ay + reach[3])),
                        background_bgr=dark)
    scene = Scene(tuple(cards), size, table, random_lighting(rng), random_shadow(rng),
                  _glare(rng, region), (), random_deck(rng), card_lift_mm=float(rng.uniform(0.6, 2.0)),
                  card_curl=float(rng.uniform(0.0, 0.05)), card_edge_shade=float(rng.uniform(0.04, 0.18)),
                  seed=int(seed), meta=(("layout", layout),))
    if cut:
        placed = _place_cut_card(rng, scene, camera, codes[-1], False) or _place_cut_card(rng, scene, camera, codes[-1], True)
        if placed is None and not auto_count:  # nowhere at the edge: lay every card out inside the view
            placed = scene.with_cards(_layout(rng, layout, codes, size, region))
        scene = placed or scene  # (a drawn count just loses the card)
    return replace(scene, distractors=_distractors(rng, scene, region))


def _layout(rng, layout: str, codes, size, region) -> list[CardPlacement]:
    cards = None
    for attempt in range(3):
        if layout == "grid":
            cards = _grid(rng, codes, size, region)
        elif layout in OVERLAP_LIMIT:
            cards = _clustered(rng, codes, size, region, layout)
        else:
            cards = _scatter(rng, codes, size, region, gap=3.0 if attempt < 2 else 0.5)
        if cards is not None:
            return cards
    # too crowded for free placement: a loose grid (jittered, a little turned), then a tidy one
    cards = _grid(rng, codes, size, region, loose=True) or _grid(rng, codes, size, region)
    if cards is None:
        raise SceneError(f"{len(codes)} cards of {size[0]} x {size[1]} mm do not fit the camera's view; use fewer cards")
    return cards


def _capacity(region: _Region, size, layout: str) -> int:
    """About how many cards the region holds comfortably in this layout (at least 1)."""
    area = region.area_mm2
    per_card = size[0] * size[1] * {"grid": 1.5, "scatter": 2.2, "touching": 1.6, "overlap": 1.4, "pile": 1.1}[layout]
    return max(1, int(area / per_card))


def _count_weights() -> np.ndarray:
    w = np.array([1.0 if k <= 12 else 0.4 for k in range(1, 21)])
    return w / w.sum()


def _glare(rng, region: _Region) -> tuple[GlareSpot, ...]:
    n = int(rng.choice([0, 1, 2], p=[0.45, 0.4, 0.15]))
    lo, hi = region.lo, region.hi
    return tuple(GlareSpot(tuple(float(v) for v in rng.uniform(lo, hi)), float(rng.uniform(25, 120)),
                           float(rng.uniform(0.05, 0.45))) for _ in range(n))
