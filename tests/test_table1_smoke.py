"""benchmarks/table1.py --smoke: every row of Table I trains, is scored and is written beside the
paper's numbers; a second run loads the checkpoints instead of training again."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from cardbot.model.baselines import MODELS, TITLES

WATCHDOG_S = 240
SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "table1.py"


@pytest.fixture(autouse=True)
def keep_threads():
    """table1.main sets torch's thread count (to 1 by default); give the next test its own back."""
    import torch

    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def _table1():
    spec = importlib.util.spec_from_file_location("table1", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_smoke_writes_every_row_beside_the_paper(tmp_path, shared_dir):
    blocks = shared_dir / "data" / "blocks"
    if not (blocks / "trainset.json.gz").is_file():
        pytest.skip("no Blocks corpus in the shared folder")
    t1 = _table1()
    out = tmp_path / "table1.md"
    args = ["--smoke", "--out", str(out), "--weights-dir", str(tmp_path / "w"), "--blocks-dir", str(blocks)]
    t1.main(args)
    text = out.read_text()
    assert "SMOKE" in text
    assert text.count("holds (") + text.count("does not hold (") == 3  # the three findings, each checked
    results = text.split("## Training")[0]
    rows = {line.split(" | ")[0].lstrip("| "): line for line in results.splitlines() if line.startswith("| ")}
    for name in MODELS:
        row = rows[TITLES[name]]
        paper_b, paper_s = t1.PAPER_BLOCKS[name], t1.PAPER_SYNTHETIC[name]
        assert f"/ {paper_b[0]:.4f}" in row and f"/ {paper_b[3]:.2f}" in row and f"/ {paper_s[1]:.2f}" in row
        assert "- /" not in row  # cardbot's number is there for every cell
    cells = json.loads(out.with_suffix(".json").read_text())["cells"]
    assert len(cells) == 2 * len(MODELS)
    for c in cells:
        assert 0.0 <= c["metrics"]["start"]["ta"] <= 1.0 and c["metrics"]["n"] == t1.SMOKE_N
        assert (c["metrics"]["end"] is None) == (c["dataset"] == "synthetic")
    trained = {c["model"] for c in cells if c["epochs"] == 1.0}
    assert trained == set(MODELS) - {"center", "random"}
    assert sorted(p.name for p in (tmp_path / "w").iterdir()) == sorted(
        f"{d}-{m}.pt" for d in ("blocks", "synthetic") for m in trained)

    # the second run loads what the first trained, and scores the same
    t1.main(args[:-2] + ["--blocks-dir", str(blocks), "--models", "lstm,lang-unet", "--out", str(tmp_path / "again.md")])
    again = json.loads((tmp_path / "again.json").read_text())["cells"]
    assert all(c["loaded"] for c in again)
    first = {(c["dataset"], c["model"]): c["metrics"] for c in cells}
    assert all(c["metrics"] == first[(c["dataset"], c["model"])] for c in again)

    # --update re-runs the rows asked for and keeps every other cell of the file, in its place
    t1.main(args + ["--models", "lstm", "--datasets", "blocks", "--update"])
    merged = json.loads(out.with_suffix(".json").read_text())["cells"]
    assert [(c["dataset"], c["model"]) for c in merged] == [(c["dataset"], c["model"]) for c in cells]
    assert all(m == c for m, c in zip(merged, cells) if (m["dataset"], m["model"]) != ("blocks", "lstm"))
    assert next(m for m in merged if (m["dataset"], m["model"]) == ("blocks", "lstm"))["loaded"]
    assert out.read_text().count("holds (") + out.read_text().count("does not hold (") == 3


def test_rejects_an_unknown_model(tmp_path):
    from cardbot.errors import BadInput

    with pytest.raises(BadInput, match="unknown model"):
        _table1().main(["--smoke", "--models", "lstm,gpt", "--out", str(tmp_path / "x.md")])


def test_a_row_cut_off_mid_training_is_resumed_then_loaded(tmp_path):
    """Across sessions: a row whose training stopped after epoch 1 (checkpoint and .resume left
    behind) goes on to epoch 2 on the next run; the run after that loads it."""
    from cardbot.data.synthetic import write_dataset
    from cardbot.model.baselines import train as T

    syn, w = tmp_path / "syn", tmp_path / "w"
    write_dataset(syn, 200, seed=0)
    row = w / "synthetic-lstm.pt"
    T.train("lstm", "synthetic", syn, T.TrainSettings(epochs=1, batch_size=16, max_train=32, max_val=32), out=row)
    assert T.resume_path(row).is_file()
    t1 = _table1()
    args = ["--smoke", "--models", "lstm", "--datasets", "synthetic", "--synthetic-dir", str(syn),
            "--weights-dir", str(w), "--max-epochs", "2"]
    t1.main(args + ["--out", str(tmp_path / "a.md")])
    (cell,) = json.loads((tmp_path / "a.json").read_text())["cells"]
    assert cell["resumed"] and cell["epochs"] == 2.0 and cell["loaded"] is None
    assert not T.resume_path(row).exists()
    _, _, meta = T.load(row)
    assert [h["epoch"] for h in meta["history"]] == [1.0, 2.0]
    assert "trained (resumed)" in (tmp_path / "a.md").read_text()
    t1.main(args + ["--out", str(tmp_path / "b.md")])
    (again,) = json.loads((tmp_path / "b.json").read_text())["cells"]
    assert again["loaded"] == str(row) and again["metrics"] == cell["metrics"]


def test_shipped_rows_are_told_apart_by_format():
    """The Blocks Lang-UNet row is the project's own model; the synthetic one is a baseline checkpoint."""
    t1 = _table1()
    weights = SCRIPT.parents[1] / "weights"
    if not (weights / "blocks-lang-unet.pt").is_file() or not (weights / "synthetic-lang-unet.pt").is_file():
        pytest.skip("shipped weights missing")
    assert t1.is_lang_unet_checkpoint(weights / "blocks-lang-unet.pt")
    assert not t1.is_lang_unet_checkpoint(weights / "synthetic-lang-unet.pt")
