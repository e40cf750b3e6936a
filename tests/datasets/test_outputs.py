"""Dataset outputs: an existing --out is refused or replaced whole, readers take only the files the card lists,
a file of the wrong columns is one line, and a failed build leaves nothing behind."""

import json

import pytest

from hybridgrasp.cli import main
from hybridgrasp.collect.stage import CollectConfig, collect
from hybridgrasp.datasets.ggcnn import read_ggcnn_split
from hybridgrasp.datasets.pg import read_pg_rows
from hybridgrasp.sim import SceneConfig, SimConfig


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("logs")
    for seed, n in ((1, 4), (2, 8)):
        collect(CollectConfig(out=root / f"h{seed}.mcap", episodes=n, seed=seed, progress=False,
                              sim=SimConfig(scene=SceneConfig(image_size=32))))
    return root


@pytest.mark.parametrize("kind", ["pg", "ggcnn"])
def test_an_existing_dataset_is_refused_then_replaced_whole_with_overwrite(logs, tmp_path, capsys, kind):
    out = tmp_path / "data"
    args = ["dataset", kind, "--rows-per-file", "1", "--no-progress", "--out", str(out)]
    assert main([*args[:2], str(logs / "h2.mcap"), *args[2:]]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert main([*args[:2], str(logs / "h1.mcap"), *args[2:]]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--overwrite" in err[0]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main([*args[:2], str(logs / "h1.mcap"), *args[2:], "--overwrite"]) == 0
    card = json.loads((out / "dataset.json").read_text())
    assert sorted(p.name for p in out.glob("*.parquet")) == card["file_names"]  # no file of the old one is left
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


def test_readers_take_only_the_files_the_card_lists(logs, tmp_path):
    assert main(["dataset", "pg", str(logs / "h1.mcap"), "--out", str(tmp_path / "pg"), "--no-progress"]) == 0
    assert main(["dataset", "ggcnn", str(logs / "h1.mcap"), "--out", str(tmp_path / "g"), "--no-progress",
                 "--val-fraction", "0"]) == 0
    rows = len(read_pg_rows(tmp_path / "pg")["reward"])
    depth, _ = read_ggcnn_split(tmp_path / "g", "train")
    for folder, name in ((tmp_path / "pg", "batch-00009.parquet"), (tmp_path / "g", "train-00009.parquet")):
        stray = sorted(folder.glob("*.parquet"))[0]
        (folder / name).write_bytes(stray.read_bytes())  # a file that is not the dataset's
    assert len(read_pg_rows(tmp_path / "pg")["reward"]) == rows
    assert len(read_ggcnn_split(tmp_path / "g", "train")[0]) == len(depth)


def test_a_file_of_the_wrong_columns_is_one_line(logs, tmp_path, capsys):
    assert main(["dataset", "pg", str(logs / "h1.mcap"), "--out", str(tmp_path / "pg"), "--no-progress"]) == 0
    fake = tmp_path / "fake"
    fake.mkdir()
    for p in (tmp_path / "pg").glob("batch-*.parquet"):
        (fake / p.name.replace("batch", "train")).write_bytes(p.read_bytes())  # H-PG rows where GGCNN's belong
    card = json.loads((tmp_path / "pg" / "dataset.json").read_text())
    names = [n.replace("batch", "train") for n in card["file_names"]]
    (fake / "dataset.json").write_text(json.dumps({**card, "kind": "ggcnn", "file_names": names}))
    capsys.readouterr()
    assert main(["train", "ggcnn", "--data", str(fake), "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a GGCNN dataset file" in err[0] and "train-00000.parquet" in err[0]


def test_a_failed_build_leaves_nothing_that_blocks_the_rerun(tmp_path, capsys):
    out = tmp_path / "pg"
    assert main(["dataset", "pg", str(tmp_path / "missing.mcap"), "--out", str(out), "--no-progress"]) == 2
    assert not out.exists() and not list(tmp_path.iterdir())
    (tmp_path / "file").write_text("x")
    assert main(["dataset", "pg", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "file" / "pg")]) == 2
    assert "a parent of it is a file" in capsys.readouterr().err
