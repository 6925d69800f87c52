"""Regenerate the detector's golden frames (virtual-tabletop renders + their truth as JSON).

    python tests/data/vision/make_golden.py

Each frame is stored as JPEG (quality 95, as a camera would deliver it) with a JSON file of
the true cards and the image->table homography. They are committed so that the detector tests
do not move when the renderer changes; rerun this only on purpose.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from cardbot.sim.tabletop import default_camera, random_camera, random_scene, render  # noqa: E402

# (name, scene seed, layout, camera: None = default overhead, else random_camera(seed))
FRAMES = (("scatter_overhead", 11, "scatter", None), ("touching_oblique", 21, "touching", 21),
          ("grid_oblique", 34, "grid", 34))


def truth_json(cards, h_img_to_table, crop_x: int = 0) -> dict:
    return {"image_to_table": h_img_to_table.tolist(),
            "cards": [{"code": c.code, "corners_px": (np.asarray(c.corners_px) - [crop_x, 0]).tolist(),
                       "center_px": [c.center_px[0] - crop_x, c.center_px[1]],
                       "visible_fraction": c.visible_fraction, "occluded": c.occluded, "cut": c.cut}
                      for c in cards]}


def main() -> None:
    for name, seed, layout, cam_seed in FRAMES:
        cam = default_camera() if cam_seed is None else random_camera(cam_seed)
        r = render(random_scene(seed, layout=layout, camera=cam), cam, seed)
        h_i2t = np.linalg.inv(cam.homography_table_to_image())
        cv2.imwrite(str(HERE / f"{name}.jpg"), r.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
        (HERE / f"{name}.json").write_text(json.dumps(truth_json(r.cards, h_i2t), indent=1))
        if name == "scatter_overhead":
            # the same frame cut through its left-most card: that card must come out "cut"
            left = min(r.cards, key=lambda c: c.center_px[0])
            crop_x = int(round(left.center_px[0]))
            shift = np.array([[1.0, 0, crop_x], [0, 1, 0], [0, 0, 1]])  # cropped px -> full px
            cut_cards = []
            for c in r.cards:
                xs = np.asarray(c.corners_px)[:, 0] - crop_x
                if xs.max() <= 0:
                    continue
                cut_cards.append(c.__class__(**{**c.__dict__, "cut": bool(xs.min() < 0)}))
            cv2.imwrite(str(HERE / "scatter_cut.jpg"), r.image_bgr[:, crop_x:], [cv2.IMWRITE_JPEG_QUALITY, 95])
            (HERE / "scatter_cut.json").write_text(json.dumps(truth_json(cut_cards, h_i2t @ shift, crop_x), indent=1))
        print(f"wrote {name}: {len(r.cards)} cards")


if __name__ == "__main__":
    main()
