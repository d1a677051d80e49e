"""Builds of many runs in one call and in worker processes, a validate that reads its tables in
batches, and the scale bench's input, on the real sim run (conftest.py): real MCAP logs, real Parquet."""

import hashlib
import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from hostile import cli, refusal

from collect.recording.log import read_episode
from datasets import build as build_module
from datasets import schema as S
from datasets.__main__ import main as datasets_main
from datasets.bench_scale import replicate, seed_logs, sources_file
from datasets.build import build, write_manifest
from datasets.validate import BATCH_ROWS, validate


def digests(d: Path, pattern: str = "*") -> dict:
    return {
        str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(d.rglob(pattern))
        if p.is_file()
    }


def split_runs(run_dir: Path, root: Path) -> tuple[Path, Path]:
    """The run's logs as two run directories: rand-a (episodes 0 and 1) and rand-b (episode 2)."""
    logs = sorted((run_dir / "episodes").glob("*.mcap"))
    a, b = root / "rand-a", root / "rand-b"
    for run, mine in ((a, logs[:2]), (b, logs[2:])):
        (run / "episodes").mkdir(parents=True)
        shutil.copyfile(run_dir / "run.json", run / "run.json")
        for f in mine:
            shutil.copyfile(f, run / "episodes" / f.name)
    return a, b


def test_two_workers_write_the_same_bytes_as_one(run_dir, tmp_path, capsys, monkeypatch):
    one, two = tmp_path / "one", tmp_path / "two"
    build([run_dir], one, ["test"], workers=1)
    # The episode rows in Arrow batches of 2 and one task in flight per worker: the same bytes.
    monkeypatch.setattr(build_module, "EPISODE_BATCH", 2)
    monkeypatch.setattr(build_module, "IN_FLIGHT_PER_WORKER", 1)
    build([run_dir], two, ["test"], workers=2)
    assert digests(one) == digests(two)  # the manifest too: its file hashes and its own
    assert validate(two) == []

    # Incremental, from the command line: one log first, then the rest in a pool of two.
    logs = sorted((run_dir / "episodes").glob("*.mcap"))
    inc = tmp_path / "inc"
    build([logs[0]], inc, ["test"])
    code, out, _ = cli(datasets_main, ["build", run_dir, "--out", inc, "--workers", "2"], capsys)
    assert code == 0 and "added 2 episodes (1 already present" in out
    assert digests(inc, "*.parquet") == digests(one, "*.parquet")
    m_inc, m_one = (json.loads((d / S.MANIFEST_FILE).read_text()) for d in (inc, one))
    assert m_inc["commands"][-1][-2:] == ["--workers", "2"]  # the build history records the command as given
    assert {k: v for k, v in m_inc.items() if k not in ("commands", S.MANIFEST_SHA256)} == {
        k: v for k, v in m_one.items() if k not in ("commands", S.MANIFEST_SHA256)
    }
    line = refusal(datasets_main, ["build", run_dir, "--out", tmp_path / "zero", "--workers", "0"], capsys, 2)
    assert "--workers=0: expected a positive number of processes" in line
    assert not (tmp_path / "zero").exists()

    # A log that does not read, in a worker: one line naming it, the dataset as it was, no staging left.
    src = tmp_path / "src"
    shutil.copytree(run_dir / "episodes", src)
    bad = src / "episode-000001.mcap"
    bad.write_bytes(bad.read_bytes()[:5000])
    before = digests(one)
    line = refusal(datasets_main, ["build", src, "--out", one, "--workers", "2"], capsys, 1)
    assert line.startswith(f"error: {bad}: not a readable MCAP episode log: truncated"), line
    assert digests(one) == before and not list(tmp_path.glob(".one.building-*"))


def test_a_list_file_and_quoted_globs_name_many_runs_incrementally(run_dir, tmp_path, capsys):
    runs = tmp_path / "runs"
    a, b = split_runs(run_dir, runs)
    lists = tmp_path / "lists"
    lists.mkdir()
    first = lists / "first.txt"
    first.write_text("# the first run only\n\n../runs/rand-a\n")
    both = lists / "both.txt"
    both.write_text(
        "# every run, relative to this file\n../runs/rand-a\n   # indented comment\n../runs/rand-*/episodes/*.mcap\n"
    )

    whole = tmp_path / "whole"
    build([run_dir], whole, ["test"])
    ds = tmp_path / "ds"
    r = build([f"@{first}"], ds, ["test"])
    assert (r["added"], r["episodes"]) == (2, 2)
    code, out, _ = cli(datasets_main, ["build", str(runs / "rand-*"), "--out", ds], capsys)  # quoted: expanded here
    assert code == 0 and "added 1 episodes (2 already present" in out
    assert digests(ds, "transitions/*") == digests(whole, "transitions/*")
    sources = [s["path"] for s in json.loads((ds / S.MANIFEST_FILE).read_text())["sources"]]
    assert sorted(Path(p).parent.parent.name for p in sources) == ["rand-a", "rand-a", "rand-b"]

    listed = tmp_path / "listed"
    r = build([f"@{both}"], listed, ["test"])  # rand-a's logs named twice (its directory, the glob): read once
    assert (r["added"], r["already_present"], r["transitions"]) == (3, 0, 7)
    assert digests(listed, "transitions/*") == digests(whole, "transitions/*")
    assert validate(listed) == []


def test_sources_that_name_nothing_are_refused_naming_them_and_nothing_is_written(run_dir, tmp_path, capsys):
    a, _ = split_runs(run_dir, tmp_path / "runs")
    lists = tmp_path / "lists"
    lists.mkdir()

    def listing(name, text):
        (lists / name).write_text(text)
        return f"@{lists / name}"

    cases = [
        (str(tmp_path / "runs" / "aep-*"), f"{tmp_path / 'runs' / 'aep-*'}: no file or directory matches this pattern"),
        (f"@{lists / 'missing.txt'}", f"@{lists / 'missing.txt'}: no such list file"),
        (listing("gone.txt", f"{a}\n../runs/rand-c\n"), f"{lists / 'gone.txt'}: line 2: ../runs/rand-c: no such file"),
        (
            listing("glob.txt", "# comment\n../runs/aep-*\n"),
            f"{lists / 'glob.txt'}: line 2: ../runs/aep-*: no file or directory matches this pattern",
        ),
        (listing("empty.txt", "# nothing yet\n\n"), f"@{lists / 'empty.txt'}: no paths or globs in it"),
        (listing("nest.txt", "@other.txt\n"), f"{lists / 'nest.txt'}: line 1: @other.txt: list files do not nest"),
    ]
    out = tmp_path / "ds"
    for source, message in cases:
        line = refusal(datasets_main, ["build", str(a), source, "--out", out], capsys, 1)
        assert line.startswith(f"error: {message}"), (source, line)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["lists", "runs"]  # no dataset, no lock, no staging


def test_validate_reads_a_long_episode_in_batches_and_counts_rows_across_them(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    f = max((ds / S.TRANSITIONS_DIR).glob("*.parquet"), key=lambda p: pq.ParquetFile(p).metadata.num_rows)
    rows = pq.read_table(f).to_pylist()
    n = 2 * BATCH_ROWS + 5  # three batches
    rows = [{**rows[i % len(rows)], "step": i} for i in range(n)]
    far = bytearray(rows[5]["obs_depth"])
    far[0:2] = (60000).to_bytes(2, "little")  # 60 m: beyond the sensor
    for i in (5, BATCH_ROWS + 8):  # in the first batch and the second
        rows[i] = {**rows[i], "obs_depth": bytes(far)}
    rows[BATCH_ROWS + 8]["coverage_after"] = 2.5
    late = 2 * BATCH_ROWS + 2
    rows[late]["next_depth"] = rows[late]["next_depth"][:100]
    garbage = b"\x89PNG not an image"
    rows[BATCH_ROWS + 9]["next_rgb"] = rows[BATCH_ROWS + 10]["obs_rgb"] = garbage  # o_t+1 and the next o_t
    rows[BATCH_ROWS + 12]["obs_rgb"] = garbage
    f.unlink()
    pq.write_table(pa.Table.from_pylist(rows, schema=S.TRANSITIONS), f)
    write_manifest(ds, json.loads((ds / S.MANIFEST_FILE).read_text()), changed=[f"{S.TRANSITIONS_DIR}/{f.name}"])
    mine = [p for p in validate(ds) if p.startswith(f"{f}:")]
    assert mine == [
        f"{f}: {n} rows, {S.EPISODES_FILE} says 3",
        f"{f}: coverage_after: 1 value(s) outside [0.0, 1.2], first row {BATCH_ROWS + 8}: 2.5",
        f"{f}: obs_depth: 2 row(s) with depths outside the sensor's 50..10000 mm (or 0, no reading), first row 5: "
        "1 pixel(s), e.g. 60000 mm",
        f"{f}: row {BATCH_ROWS + 9} next_rgb does not decode to a 640x360 image",
        f"{f}: row {BATCH_ROWS + 10} obs_rgb does not decode to a 640x360 image",
        f"{f}: row {BATCH_ROWS + 12} obs_rgb does not decode to a 640x360 image",
        f"{f}: row {late} next_depth has 100 bytes, expected {2 * 640 * 360}",
    ]


def test_label_duplicates_are_compared_as_values(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    eid = json.loads((ds / S.MANIFEST_FILE).read_text())["sources"][0]["episode_id"]
    base = {"episode_id": eid, "obs_index": 0, "kind": "pick", "source": "human", "labeler": "x", "round": 0}
    labels = [
        {**base, "u": 10.0, "v": 10.0},
        {**base, "u": 10.0, "v": 10.0},  # the same label again
        {**base, "u": 0.0, "v": 5.0},
        {**base, "u": -0.0, "v": 5.0},  # -0.0 == 0.0
        {**base, "u": 10.0, "v": 10.0, "labeler": "y"},  # another labeller's: not a duplicate
        {**base, "obs_index": 99, "u": 1.0, "v": 1.0},
        {**base, "obs_index": 99, "u": 1.0, "v": 1.0},  # off the dataset: reported as such, not as a duplicate
    ]
    f = ds / S.LABELS_DIR / "dupes.parquet"
    pq.write_table(pa.Table.from_pylist(labels, schema=S.LABELS), f)
    write_manifest(ds, json.loads((ds / S.MANIFEST_FILE).read_text()))
    missing = f"points at observation 99 of episode {eid}, which the dataset does not hold"
    assert [p for p in validate(ds) if p.startswith(f"{f}:")] == [
        f"{f}: row 1 duplicates an earlier label",
        f"{f}: row 3 duplicates an earlier label",
        f"{f}: row 5 {missing}",
        f"{f}: row 6 {missing}",
    ]


def test_the_scale_bench_replicates_real_logs_under_new_hashes(run_dir, tmp_path):
    seeds = seed_logs([run_dir])
    assert sorted(n for _, n in seeds) == [1, 3, 3]
    copies = replicate(seeds, tmp_path / "runs", 15)
    assert sum(n for _, n in copies) == 17 and len(copies) == 7  # whole episodes: 3 + 3 + 1 + 3 + 3 + 1 + 3
    assert len({hashlib.sha256(p.read_bytes()).digest() for p, _ in copies}) == 7
    for i, (p, n) in enumerate(copies):
        ep, seed = read_episode(p), read_episode(seeds[i % 3][0])
        assert ep.metadata["episode_index"] == str(i) and len(ep.steps) == n
        assert [s.observation.rgb_png for s in ep.steps] == [s.observation.rgb_png for s in seed.steps]
        assert [s.record for s in ep.steps] == [s.record for s in seed.steps]
    listing = tmp_path / "runs-10.txt"
    assert sources_file(copies, 10, listing) == 10
    r = build([f"@{listing}"], tmp_path / "ds", ["test"])
    assert (r["episodes"], r["transitions"]) == (4, 10)


def test_the_scale_bench_prints_its_table_and_figures(run_dir, capsys):
    code, out, _ = cli(
        datasets_main,
        ["bench-scale", "--sizes", "7", "--workers", "1", "--loader-seconds", "0", "--logs", run_dir, "--json"],
        capsys,
    )
    assert code == 0, out
    table, figures = out.split("\n{", 1)
    figures = json.loads("{" + figures)
    (row,) = figures["sizes"]
    assert row["transitions"] == 7 and row["builds"][0]["workers"] == 1
    assert row["builds"][0]["peak_mb"] > row["builds"][0]["import_mb"] > 0 and row["validate"]["seconds"] > 0
    build_head, validate_head = (
        line.split() for line in table.splitlines() if line.startswith(("build ", "validate "))
    )
    assert build_head[:4] == ["build", "transitions", "logs", "MB"] and validate_head[:3] == [
        "validate",
        "transitions",
        "seconds",
    ]
