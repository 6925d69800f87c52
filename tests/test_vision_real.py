"""The card detector on real phone photos (shared/data/card-photos; never trained on).

Thresholds sit below what `python benchmarks/real_photos.py` measured (see
benchmarks/results/real_photos.md), so a real regression in finding or reading cards fails.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from cardbot.vision.identify import DEFAULT_WEIGHTS

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="shipped identifier weights missing")


@pytest.fixture(scope="module")
def scores(request):
    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "card-photos"
    if not (shared / "labels_readable.csv").exists():
        pytest.skip(f"real photos not present at {shared}")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_photos

    return real_photos.run(shared, sheet=None)


def test_clearly_visible_cards_are_found(scores):
    assert scores["clear_cards"] >= 90
    assert scores["clear_recall"] >= 0.7


def test_outlines_sit_on_the_card_edges(scores):
    assert scores["clear_median_outline_iou"] >= 0.85
    assert scores["clear_outline_on_edges"] >= 0.8


def test_found_cards_are_read(scores):
    assert scores["clear_identity_accuracy"] >= READ_AT_LEAST


def test_few_detections_match_no_card(scores):
    assert scores["unmatched_detections"] <= 0.3 * scores["detections"]


READ_AT_LEAST = 0.6
