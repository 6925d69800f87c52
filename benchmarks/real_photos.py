"""Score the card detector on the 44 real phone photos (shared/data/card-photos); never train on them.

    python benchmarks/real_photos.py --sheet /tmp/real_sheet.png

The photos are stretched to 640x640 and uncalibrated, so the detector runs without a
homography. Labels are axis-aligned boxes around each card's visible part.

"Clearly visible" rule: a labelled card whose box overlaps the other labelled boxes of its
photo by at most 20 % of its own area (boxes of fanned or stacked cards overlap far more).

Scoring: each labelled card is matched to the detection whose outline's bounding box has the
highest IoU with its box (at least 0.5). Reported: recall of clearly visible cards, the outline
IoU (median; share >= 0.8, i.e. the outline sits on the card's edges), identity accuracy of the
found clearly visible cards ("unknown" counts as not right), and the same for all cards.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "card-photos"
CLEAR_OVERLAP = 0.2
MATCH_IOU = 0.5
ON_EDGES_IOU = 0.8


def load_labels(data: Path) -> dict[str, list[tuple[str, np.ndarray]]]:
    """image name -> [(code, box (x0, y0, x1, y1) px)]."""
    out: dict[str, list] = defaultdict(list)
    with (data / "labels_readable.csv").open() as f:
        for row in csv.DictReader(f):
            cx, cy, w, h = (float(row[k]) for k in ("cx_px", "cy_px", "w_px", "h_px"))
            out[row["image"]].append((row["card"], np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])))
    return out


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / max(union, 1e-9)


def clearly_visible(boxes: list[np.ndarray]) -> list[bool]:
    """Whether each box overlaps the union of the others by at most CLEAR_OVERLAP of its area."""
    out = []
    for i, a in enumerate(boxes):
        x0, y0, x1, y1 = (int(round(v)) for v in a)
        w, h = max(x1 - x0, 1), max(y1 - y0, 1)
        cover = np.zeros((h, w), bool)
        for j, b in enumerate(boxes):
            if i != j:
                bx0, by0 = max(int(round(b[0])) - x0, 0), max(int(round(b[1])) - y0, 0)
                bx1, by1 = min(int(round(b[2])) - x0, w), min(int(round(b[3])) - y0, h)
                if bx1 > bx0 and by1 > by0:
                    cover[by0:by1, bx0:bx1] = True
        out.append(cover.mean() <= CLEAR_OVERLAP)
    return out


def run(data: Path, sheet: Path | None, weights: Path | None = None) -> dict:
    import cv2
    import torch

    torch.set_num_threads(1)
    from cardbot.vision.detector import detect
    from cardbot.vision.identify import load_identifier

    ident = load_identifier() if weights is None else load_identifier(str(weights))
    labels = load_labels(data)
    stats = defaultdict(int)
    ious, ious_clear, times, tiles, wrong = [], [], [], [], []
    for name in sorted(labels):
        image = cv2.imread(str(data / "images" / name))
        t0 = time.perf_counter()
        dets = detect(image, identifier=ident)
        times.append(time.perf_counter() - t0)
        det_boxes = [np.r_[d.corners_px.min(0), d.corners_px.max(0)] for d in dets]
        cards = labels[name]
        clear = clearly_visible([b for _, b in cards])
        stats["detections"] += len(dets)
        matched_dets = set()
        for (code, box), is_clear in zip(cards, clear):
            scores = [box_iou(box, db) for db in det_boxes]
            k = int(np.argmax(scores)) if scores else -1
            found = k >= 0 and scores[k] >= MATCH_IOU
            group = "clear" if is_clear else "other"
            stats[f"{group}_n"] += 1
            if not found:
                continue
            matched_dets.add(k)
            stats[f"{group}_found"] += 1
            ious.append(scores[k])
            if is_clear:
                ious_clear.append(scores[k])
            stats[f"{group}_id_ok"] += dets[k].card == code
            stats[f"{group}_unknown"] += dets[k].card == "unknown"
            if dets[k].card not in (code, "unknown"):
                wrong.append((name[:15], code, dets[k].card, round(dets[k].confidence, 2)))
        stats["unmatched_detections"] += len(dets) - len(matched_dets)
        if sheet is not None:
            tiles.append(_overlay(image, dets, cards, clear))
    if sheet is not None and tiles:
        _write_sheet(tiles, sheet)
    clear_found = max(stats["clear_found"], 1)
    all_found = max(stats["clear_found"] + stats["other_found"], 1)
    return {
        "photos": len(labels),
        "clear_cards": stats["clear_n"], "other_cards": stats["other_n"],
        "clear_recall": stats["clear_found"] / max(stats["clear_n"], 1),
        "all_recall": (stats["clear_found"] + stats["other_found"]) / max(stats["clear_n"] + stats["other_n"], 1),
        "clear_median_outline_iou": statistics.median(ious_clear) if ious_clear else float("nan"),
        "clear_outline_on_edges": float(np.mean(np.array(ious_clear) >= ON_EDGES_IOU)) if ious_clear else float("nan"),
        "clear_identity_accuracy": stats["clear_id_ok"] / clear_found,
        "clear_unknown": stats["clear_unknown"] / clear_found,
        "all_identity_accuracy": (stats["clear_id_ok"] + stats["other_id_ok"]) / all_found,
        "unmatched_detections": stats["unmatched_detections"], "detections": stats["detections"],
        "median_time_ms": 1000 * statistics.median(times),
        "wrong_examples": wrong[:15],
    }


def _overlay(image, dets, cards, clear):
    import cv2

    img = image.copy()
    for (code, box), is_clear in zip(cards, clear):
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        cv2.rectangle(img, (x0, y0), (x1, y1), (255, 200, 0) if is_clear else (160, 160, 160), 1)
        cv2.putText(img, code, (x0 + 2, y1 - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 200, 0), 1, cv2.LINE_AA)
    for d in dets:
        colour = (0, 0, 255) if "cut" in d.flags else ((255, 0, 255) if "occluded" in d.flags else (0, 220, 0))
        cv2.polylines(img, [np.round(d.corners_px * 4).astype(np.int32)], True, colour, 2, cv2.LINE_AA, shift=2)
        cv2.circle(img, tuple(int(v) for v in np.round(d.corners_px[0])), 4, (0, 0, 255), -1)
        label = f"{d.card} {d.confidence:.2f}"
        org = (int(d.center_px[0]) - 30, int(d.center_px[1]))
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return cv2.resize(img, (400, 400), interpolation=cv2.INTER_AREA)


def _write_sheet(tiles, path: Path) -> None:
    import cv2

    cols = 4
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows))


def write_report(res: dict, path: Path, command: str) -> None:
    lines = ["# Card detector on real photos", "", f"Command: `{command}`", "",
             f"{res['photos']} photos (shared/data/card-photos, 640x640 stretched, no calibration); "
             f"{res['clear_cards']} clearly visible labelled cards, {res['other_cards']} more overlapped ones. "
             "Rules: see the docstring of benchmarks/real_photos.py. These photos were never trained on.", "",
             "| metric | value |", "|---|---|",
             f"| recall, clearly visible cards | {res['clear_recall']:.3f} |",
             f"| recall, all labelled cards | {res['all_recall']:.3f} |",
             f"| median outline IoU (box), clear cards | {res['clear_median_outline_iou']:.3f} |",
             f"| outline on the edges (IoU >= {ON_EDGES_IOU}), clear cards | {res['clear_outline_on_edges']:.3f} |",
             f"| identity accuracy, found clear cards | {res['clear_identity_accuracy']:.3f} |",
             f"| reported unknown, found clear cards | {res['clear_unknown']:.3f} |",
             f"| identity accuracy, all found cards | {res['all_identity_accuracy']:.3f} |",
             f"| detections matching no label | {res['unmatched_detections']} of {res['detections']} |",
             f"| median detect time (640x640) | {res['median_time_ms']:.1f} ms |", "",
             "Wrong readings (photo, true, read, confidence): " + str(res["wrong_examples"]), ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--sheet", type=Path, default=None, help="write an overlay contact sheet (PNG) here")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "real_photos.md")
    ap.add_argument("--weights", type=Path, default=None, help="identifier weights (default: the shipped ones)")
    args = ap.parse_args(argv)
    res = run(args.data, args.sheet, args.weights)
    for k, v in res.items():
        print(f"{k}: {v}")
    write_report(res, args.out, "python benchmarks/real_photos.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
