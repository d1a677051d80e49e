"""Hostile inputs to `python -m collect`, `python -m datasets` and the browser GUI's HTTP API
(collect/interfaces/web.py), on a real sim run, real MCAP logs, a real Parquet dataset and real checkpoint files.

Each bad input gets a non-zero exit (or a 4xx), one line naming the bad file, field or value and what
was expected, no traceback, and leaves the files already there byte-identical. Paths with spaces and
non-ASCII letters work. The commands run in this process (`main(argv)`); the table of every input and
its line is in docs/security.md. Train, evaluate and kill -9: tests/train/test_hostile_inputs_train_evaluate.py.
"""

import json
import shutil
import threading
import time
import urllib.request
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from hostile import (
    cli,
    damaged_copies,
    disk_full,
    kp_checkpoint,
    read_only,
    refusal,
    snapshot,
)
from web_browser import http

from collect.__main__ import main as collect_main
from datasets import schema as S
from datasets.__main__ import main as datasets_main
from datasets.build import build

QUICK = ["--workers", "1", "--reset-every", "1", "primitives.crumple_drops=2"]


@pytest.fixture(scope="module")
def files(run_dir, tmp_path_factory):
    """A real dataset (built from the session's RAND run), the user's other files, and bad inputs
    made from real ones: a log cut in half, random bytes, empty files, a Parquet table given as a
    log, damaged checkpoints, and a KP checkpoint."""
    base = tmp_path_factory.mktemp("hostile")
    ds = base / "ds"
    build([run_dir], ds, ["test"])
    log = sorted((run_dir / "episodes").glob("*.mcap"))[0]
    notes = base / "notes.txt"
    notes.write_text("my notes, not a run or a dataset\n")
    kp = kp_checkpoint(base / "kp.ckpt")
    return {
        "base": base,
        "ds": ds,
        "log": log,
        "notes": notes,
        "kp": kp,
        "log_bad": damaged_copies(log, base / "logs"),
        "ckpt_bad": damaged_copies(kp, base / "ckpts"),
        "parquet": sorted((ds / S.TRANSITIONS_DIR).glob("*.parquet"))[0],
    }


def damaged_dataset(ds: Path, where: Path, rel: str, how: str) -> Path:
    """A copy of dataset `ds` at `where` whose file `rel` is cut in half, random bytes or empty."""
    shutil.copytree(ds, where)
    made = damaged_copies(ds / rel, where.parent / f"{where.name}-bad")
    shutil.copyfile(made[how], where / rel)
    return where


# ---- python -m collect ---------------------------------------------------------------------------


def test_collect_refuses_bad_policies_counts_and_overrides_in_one_line(files, tmp_path, capsys):
    out = tmp_path / "run"
    cases = [
        (["nosuch", "--n", "3"], 2, "invalid choice: 'nosuch' (choose from"),
        (["rand", "--n", "-3"], 2, "--n=-3: expected a positive number of transitions"),
        (["rand", "--n", "0"], 2, "--n=0: expected a positive number of transitions"),
        (["rand", "--n", str(10**20)], 2, f"--n={10**20}: expected at most 10,000,000 transitions in one run"),
        (["rand", "--n", "abc"], 2, "argument --n: invalid int value: 'abc'"),
        (["rand", "--n", "1", "--workers", "0"], 2, "--workers=0: expected a positive integer"),
        (
            ["rand", "--n", "1", "--split", "holdout"],
            2,
            "--split='holdout': unknown split; expected one of train, val, test",
        ),
        (["aep", "--n", "1", "policy.nosuch=1"], 2, "policy.nosuch: no such key in the config; check its spelling"),
        (["aep", "--n", "1", "+nosuch=1"], 2, "+nosuch: unknown key(s) ['nosuch']"),
        (["aep", "--n", "1", "policy.k_far=abc"], 1, "policy.k_far=abc: expected a number"),
        (["rand", "--n", "1", "--ckpt", files["kp"]], 2, "policy 'rand' takes no checkpoint"),
    ]
    for argv, code, message in cases:
        line = refusal(collect_main, [*argv, "--out", out], capsys, code)
        assert message in line, (argv, line)
        assert not out.exists(), argv


def test_collect_refuses_a_checkpoint_of_another_model_or_a_damaged_one_before_the_run_exists(files, tmp_path, capsys):
    out = tmp_path / "run"
    bad = files["ckpt_bad"]
    cases = [
        (files["kp"], f"ckpt={files['kp']}: a 'kp_fcn' checkpoint; this policy needs one of ['pick_fcn']"),
        (bad["truncated"], f"ckpt={bad['truncated']}: truncated or damaged ("),
        (
            bad["random"],
            f"--ckpt {bad['random']}: binary data of another format, not a PyTorch checkpoint; "
            "expected a training run's",
        ),
        (bad["empty"], f"--ckpt {bad['empty']}: an empty file, not a PyTorch checkpoint"),
    ]
    for ckpt, message in cases:
        before = snapshot(ckpt)
        argv = ["lp0ap1", "--n", "1", "--ckpt", ckpt, "--out", out, *QUICK]
        line = refusal(collect_main, argv, capsys, 1)
        assert message in line, line
        assert not out.exists() and snapshot(ckpt) == before
    assert (
        "run directory" not in cli(collect_main, argv, capsys)[1]
    )  # no run directory is announced for a refused checkpoint


def test_collect_out_that_is_a_file_read_only_or_on_a_full_disk_is_one_line_and_nothing_is_touched(
    files, tmp_path, capsys, monkeypatch
):
    notes = files["notes"]
    before = snapshot(notes)
    line = refusal(collect_main, ["rand", "--n", "1", "--out", notes, *QUICK], capsys, 1)
    assert (
        f"--out {notes}: exists and is not a directory; expected a new path, an empty directory or a run directory"
        in line
    )
    assert snapshot(notes) == before

    with read_only(tmp_path / "locked") as locked:
        line = refusal(collect_main, ["rand", "--n", "1", "--out", locked / "run", *QUICK], capsys, 1)
    assert line == f"error: {locked / 'run'}: cannot create the run directory (Permission denied); choose another --out"
    assert not any(locked.iterdir())

    monkeypatch.setattr(
        "collect.recording.run_dir.write_atomic", disk_full
    )  # run.json's write, the first file of a run
    out = tmp_path / "full"
    line = refusal(collect_main, ["rand", "--n", "1", "--out", out, *QUICK], capsys, 1)
    assert (
        line == f"error: {out / 'run.json'}: cannot write it: the disk is full (no space left on device); "
        "fix that and re-run the same command"
    )
    assert not (out / "run.json").exists()


def test_collect_inspect_of_a_file_or_a_damaged_run_json_is_one_line(files, tmp_path, capsys):
    line = refusal(collect_main, ["inspect", files["notes"]], capsys, 1)
    assert (
        line == f"error: {files['notes']}: not a directory; expected a run directory (the --out of python -m collect "
        "<policy>)"
    )
    run = tmp_path / "run"
    run.mkdir()
    for text, message in (
        ("{not json", "unreadable (Expecting property name"),
        ("[1, 2]", "a JSON list, not the run.json of a collection run"),
    ):
        (run / "run.json").write_text(text)
        assert message in refusal(collect_main, ["inspect", run], capsys, 1)


def test_collect_and_build_into_paths_with_spaces_and_non_ascii_letters_work(files, tmp_path, capsys):
    out = tmp_path / "runs with spaces" / "ünïcødé ✓ run"
    code, stdout, err = cli(collect_main, ["rand", "--n", "1", "--out", out, *QUICK], capsys)
    assert code == 0, err
    assert len(list((out / "episodes").glob("*.mcap"))) == 1 and f"in {out}" in stdout
    ds = tmp_path / "data sets" / "dätä ✓"
    code, stdout, err = cli(datasets_main, ["build", out, "--out", ds], capsys)
    assert code == 0 and "added 1 episodes" in stdout, err
    code, stdout, err = cli(datasets_main, ["validate", ds], capsys)
    assert code == 0 and stdout.strip() == f"{ds}: valid", err
    code, stdout, err = cli(datasets_main, ["info", ds], capsys)
    assert code == 0 and "1 episodes, 1 transitions" in stdout, err


# ---- python -m datasets --------------------------------------------------------------------------


def test_build_refuses_damaged_logs_by_name_and_the_dataset_is_byte_identical(files, capsys):
    ds, bad = files["ds"], files["log_bad"]
    expected = "expected an episode log written by python -m collect"
    cases = [
        (bad["truncated"], f"{bad['truncated']}: not a readable MCAP episode log: truncated ("),
        (
            bad["random"],
            f"{bad['random']}: not a readable MCAP episode log: not an MCAP file (it does not begin with the MCAP "
            "magic bytes)",
        ),
        (bad["empty"], f"{bad['empty']}: not a readable MCAP episode log: an empty file (0 bytes)"),
        (files["parquet"], f"{files['parquet']}: not a readable MCAP episode log: a Parquet file (a dataset's table)"),
        (files["base"] / "nosuch.mcap", f"{files['base'] / 'nosuch.mcap'}: no such file or directory"),
    ]
    before = snapshot(ds)
    for source, message in cases:
        line = refusal(datasets_main, ["build", source, "--out", ds], capsys, 1)
        assert line.startswith(f"error: {message}"), line
        assert source.name == "nosuch.mcap" or line.endswith(expected), line
        assert snapshot(ds) == before, source


def test_build_out_that_is_a_file_read_only_or_on_a_full_disk_is_one_line_and_nothing_is_touched(
    files, tmp_path, capsys, monkeypatch
):
    notes, log = files["notes"], files["log"]
    before = snapshot(notes)
    line = refusal(datasets_main, ["build", log, "--out", notes], capsys, 1)
    assert f"--out {notes}: exists and is not a directory; expected a new path, an empty directory or a dataset" in line
    assert snapshot(notes) == before

    with read_only(tmp_path / "locked") as locked:
        line = refusal(datasets_main, ["build", log, "--out", locked / "ds"], capsys, 1)
    assert (
        line == f"error: {locked / '.ds.lock'}: cannot create the lock file (Permission denied); "
        f"check that {locked} is writable"
    )
    assert not any(locked.iterdir())

    copy = tmp_path / "ds"
    build([log], copy, ["test"])  # one episode of the run: the build below adds the others
    before = snapshot(copy)
    monkeypatch.setattr("datasets.build.pq.write_table", disk_full)  # every Parquet write of the build
    line = refusal(datasets_main, ["build", log.parent, "--out", copy], capsys, 1)
    assert (
        line.startswith(f"error: {copy}: writing ")
        and "the disk is full (no space left on device)" in line
        and "unchanged" in line
    ), line
    assert snapshot(copy) == before and not list(tmp_path.glob(".ds.building-*"))


def test_validate_and_info_name_a_truncated_random_or_empty_parquet_file(files, tmp_path, capsys):
    ds = files["ds"]
    table = sorted((ds / S.TRANSITIONS_DIR).glob("*.parquet"))[0].relative_to(ds).as_posix()
    for how in ("truncated", "random", "empty"):
        bad = damaged_dataset(ds, tmp_path / f"ds-{how}", table, how)
        before = snapshot(bad)
        line = refusal(datasets_main, ["validate", bad], capsys, 1)
        assert (
            line
            == f"error: {bad / table}: content differs from its sha256 in manifest.json (corrupted or modified after "
            "it was written)"
        )
        line = refusal(datasets_main, ["info", bad], capsys, 1)  # info reads each table's footer
        assert line.startswith(f"error: {bad / table}: unreadable as Parquet (") and line.endswith(
            "`python -m datasets validate`"
        ), line
        assert snapshot(bad) == before
    reasons = {
        "truncated": "Parquet magic bytes not found in footer",
        "random": "Parquet magic bytes not found in footer",
        "empty": "Parquet file size is 0 bytes",
    }
    for how, reason in reasons.items():
        bad = damaged_dataset(ds, tmp_path / f"episodes-{how}", S.EPISODES_FILE, how)
        before = snapshot(bad)
        for command in ("info", "validate"):
            line = refusal(datasets_main, [command, bad], capsys, 1)
            if command == "info":
                assert line.startswith(f"error: {bad / S.EPISODES_FILE}: unreadable as Parquet (") and reason in line, (
                    line
                )
                assert line.endswith("check the dataset with `python -m datasets validate`"), line
            else:
                assert line.startswith(f"error: {bad / S.EPISODES_FILE}: content differs from its sha256"), line
        assert snapshot(bad) == before


def test_build_and_label_on_top_of_a_damaged_dataset_are_refused_and_it_is_left_as_it_was(
    files, run_dir, tmp_path, capsys
):
    ds = files["ds"]
    table = sorted((ds / S.TRANSITIONS_DIR).glob("*.parquet"))[0].relative_to(ds).as_posix()
    bad = damaged_dataset(ds, tmp_path / "ds", table, "truncated")
    before = snapshot(bad, beside=False)
    expected = (
        f"error: {bad / table}: content differs from its sha256 in manifest.json (corrupted or modified after it was "
        f"written); nothing was written: rebuild {bad} from its logs into a new directory "
        f"(`python -m datasets validate {bad}` lists every problem)"
    )
    for argv in (["build", run_dir, "--out", bad], ["label", bad, "--labeler", "oracle"]):
        line = refusal(datasets_main, argv, capsys, 1)
        assert line == expected or (
            argv[0] == "label" and line.startswith(f"error: {bad / table}: unreadable as Parquet")
        ), line
        assert snapshot(bad, beside=False) == before, argv
        assert sorted(p.name for p in tmp_path.iterdir()) == [".ds.lock", "ds", "ds-bad"], argv  # no staging left


def test_datasets_refuses_what_is_not_a_dataset_and_bad_numbers_in_one_line(files, run_dir, tmp_path, capsys):
    notes, ds = files["notes"], files["ds"]
    before = snapshot(ds)
    cases = [
        (["info", run_dir], 1, f"error: {run_dir}: not a dataset (no manifest.json)"),
        (["validate", notes], 1, f"error: {notes}: not a dataset (no manifest.json)"),
        (["label", ds, "--labeler", "oracle", "--round", "-1"], 2, "--round=-1: expected a non-negative integer"),
        (["label", ds, "--labeler", "human"], 2, "label --labeler human: --kind is required (pick, keypoint or fold)"),
        (["label", ds, "--labeler", "gpt"], 2, "argument --labeler: invalid choice: 'gpt'"),
        (
            ["dagger", "--out", tmp_path / "v0", "--round", "0", "--policy", "rand", "--n", "0"],
            2,
            "--n=0: expected a positive number of transitions",
        ),
        (
            ["dagger", "--out", tmp_path / "v0", "--round", "0", "--policy", "rand", "--n", str(10**12)],
            2,
            f"--n={10**12}: expected a positive number of transitions, at most 10,000,000",
        ),
        (
            ["dagger", "--out", tmp_path / "v0", "--round", "-2", "--policy", "rand", "--n", "1"],
            2,
            "--round=-2: expected a non-negative integer",
        ),
        (
            ["export", ds, "--format", "lerobot", "--out", notes],
            1,
            f"error: {notes}: already exists and is not empty; refusing to overwrite it",
        ),
        (["build", files["log"], "--out", tmp_path / "x", "--bogus"], 2, "unrecognized arguments: --bogus"),
    ]
    notes_before = snapshot(notes)
    for argv, code, message in cases:
        line = refusal(datasets_main, argv, capsys, code)
        assert message in line, (argv, line)
    assert (
        snapshot(ds) == before
        and snapshot(notes) == notes_before
        and not (tmp_path / "v0").exists()
        and not (tmp_path / "x").exists()
    )


# ---- the GUI's HTTP API --------------------------------------------------------------------------


def _request(url: str, method: str, body: bytes | None = None) -> tuple[int, dict]:
    req = urllib.request.Request(
        url, data=body, method=method, headers={"Content-Type": "application/json"} if body is not None else {}
    )
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_the_labelling_api_answers_malformed_requests_with_a_4xx_naming_the_problem_and_writes_nothing(
    files, tmp_path, capfd
):
    from collect.interfaces.web import Server
    from datasets.label_web import LabelSession

    ds = tmp_path / "ds"
    shutil.copytree(files["ds"], ds)
    before = snapshot(ds)
    server = Server(LabelSession(ds, "pick", "alice"), port=0).start()
    url = f"http://127.0.0.1:{server.port}/"
    try:
        assert http(url + "api/label/state")[1]["current"]["item"] == 0
        posts = [
            (b"{bad json", 400, "body: not JSON (Expecting property name enclosed in double quotes)"),
            (b"[" * 50_000, 400, "body: JSON nested too deeply; expected an object of a few levels"),
            (b'{"item": 0, "labels": [{"u": NaN, "v": 1}]}', 400, "body: not JSON (NaN is not a number JSON allows)"),
            (b"[1, 2]", 422, "body: expected a JSON object, got [1, 2]"),
            (b'{"item": 0}', 422, "body: missing labels"),
            (b'{"labels": []}', 422, "body: missing item"),
            (
                b'{"item": 0, "labels": [{"u": 640, "v": 10}]}',
                422,
                "labels[0]: point u,v=(640, 10) outside the 640x360 image; expected u in [-0.5, 639.5), v in [-0.5, "
                "359.5)",
            ),
            (
                b'{"item": 0, "labels": [{"u": 10, "v": -1}]}',
                422,
                "labels[0]: point u,v=(10, -1) outside the 640x360 image; expected u in [-0.5, 639.5), v in [-0.5, "
                "359.5)",
            ),
            (b'{"item": 0, "labels": [{"u": "10", "v": 1}]}', 422, 'labels[0].u="10": expected a finite number'),
            (b'{"item": "0", "labels": [{"u": 10, "v": 1}]}', 422, 'item="0": expected an integer'),
            (
                b'{"item": 0, "labels": [{"u": 10, "v": 1}], "path": "../manifest.json"}',
                422,
                "body: unknown key(s) ['path']; expected item, labels",
            ),
            (b"x" * 70_000, 413, "body of 70000 bytes: larger than 65536"),
        ]
        for raw, status, detail in posts:
            assert _request(url + "api/label/submit", "POST", raw) == (status, {"detail": detail}), raw[:40]
        assert http(url + "api/label/submit", raw=b"item=0", content_type="text/plain") == (
            415,
            {"detail": "content-type 'text/plain': expected application/json"},
        )
        gets = [
            ("api/nosuch", 404, "/api/nosuch: no such page or API"),
            ("api/label/image/-1", 404, "observation '-1': not one this server serves (0 .. 9)"),
            (
                "api/label/image/99999999999999999999",
                404,
                "observation '99999999999999999999': not one this server serves (0 .. 9)",
            ),
            ("api/label/aep/0?u=abc&v=1", 422, "u='abc', v='1': expected numbers"),
            (
                "api/label/aep/0?u=5000&v=1",
                422,
                "pick: point u,v=(5000, 1) outside the 640x360 image; expected u in [-0.5, 639.5), v in [-0.5, 359.5)",
            ),
            ("api/label/aep/0?u=1e400&v=1", 422, "pick.u=Infinity: expected a finite number"),
        ]
        for path, status, detail in gets:
            assert http(url + path) == (status, {"detail": detail}), path
        assert _request(url + "api/label/submit", "GET") == (405, {"detail": "GET /api/label/submit: not allowed here"})
        assert _request(url + "api/label/state", "POST", b"{}") == (
            405,
            {"detail": "POST /api/label/state: not allowed here"},
        )
        assert _request(url + "api/label/skip", "DELETE") == (
            405,
            {"detail": "DELETE /api/label/skip: not allowed here"},
        )
        assert http(url + "api/label/state")[1]["position"] == 0 and http(url + "api/label/state")[1]["labels"] == 0
    finally:
        server.stop()
    assert snapshot(ds) == before  # no label file, no manifest change
    assert "Traceback" not in capfd.readouterr().err  # the server's own log: no 500 anywhere


def test_the_teleop_api_refuses_bad_actions_and_only_a_good_one_reaches_the_cell(cell, capfd):
    from collect.interfaces.web import Server, TeleopSession

    session = TeleopSession("flatten")
    server = Server(session, port=0).start()
    url = f"http://127.0.0.1:{server.port}/"
    cell.reset()
    obs = cell.observe()  # here: the shared cell's GL context must stay current on this (the main) thread
    decided = {}
    waiter = threading.Thread(target=lambda: decided.update(d=session.wait(obs, can_end=True)), daemon=True)
    waiter.start()
    try:
        deadline = time.time() + 60
        while session.state()["waiting"] != "done" and time.time() < deadline:
            time.sleep(0.02)
        seq = session.state()["seq"]
        cases = [
            (
                {"seq": seq, "pick": [700, 10], "place": [10, 10]},
                422,
                "pick=(700, 10): outside the 640x360 image; expected u in [0, 639], v in [0, 359]",
            ),
            (
                {"seq": seq, "pick": [10, 10], "place": [10, -5]},
                422,
                "place=(10, -5): outside the 640x360 image; expected u in [0, 639], v in [0, 359]",
            ),
            ({"seq": seq, "pick": [10, 10]}, 422, "body: missing place"),
            ({"seq": seq, "pick": [10], "place": [20, 20]}, 422, "pick=[10]: expected [u, v]"),
            (
                {"seq": seq + 5, "pick": [10, 10], "place": [20, 20]},
                409,
                f"seq={seq + 5}: not the observation on the cell now ({seq}); the page shows an old image",
            ),
        ]
        for body, status, detail in cases:
            assert http(url + "api/teleop/action", body) == (status, {"detail": detail}), body
        assert http(url + "api/teleop/end", {"seq": seq, "start": "inside_out"}) == (
            422,
            {"detail": "start=\"inside_out\": expected one of ['crumpled', 'flat'] or null (the policy's own start)"},
        )
        assert _request(url + "api/teleop/action", "POST", b"{not json")[0] == 400
        assert http(url + "api/teleop/image/0") == (
            404,
            {"detail": f"observation '0': not the one on the cell now ({seq})"},
        )
        assert not decided and session.state()["total"] == 0
        assert http(url + "api/teleop/action", {"seq": seq, "pick": [300, 180], "place": [320, 190]}) == (
            200,
            {"ok": True, "seq": seq},
        )
        waiter.join(10)
        assert (
            decided["d"].kind == "action"
            and decided["d"].pick == (300.0, 180.0)
            and decided["d"].place == (320.0, 190.0)
        )
    finally:
        server.stop()
    assert "Traceback" not in capfd.readouterr().err


# ---- a dataset whose logged cell config names something else to build ----------------------------


def _with_logged_cell(ds: Path, where: Path, cell: dict, perception: bool = True) -> Path:
    """A copy of dataset `ds` whose episodes record `cell` as the cell they were collected on (and, with
    `perception=False`, no perception: a dataset from before logs recorded it), its hashes rewritten
    so that it validates: what someone could hand over."""
    import pyarrow as pa

    from datasets.build import write_manifest

    shutil.copytree(ds, where)
    table = pq.read_table(where / S.EPISODES_FILE)
    rows = [{**r, "cell": json.dumps(cell), **({} if perception else {"perception": None})} for r in table.to_pylist()]
    (where / S.EPISODES_FILE).unlink()
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), where / S.EPISODES_FILE)
    write_manifest(where, json.loads((where / S.MANIFEST_FILE).read_text()), changed=[S.EPISODES_FILE])
    return where


def test_a_logged_cell_config_naming_another_target_is_refused_and_nothing_of_it_runs(files, tmp_path, capsys):
    from collect.interfaces.web import Server
    from datasets.label_web import LabelSession

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    sim = json.loads(pq.read_table(files["ds"] / S.EPISODES_FILE).to_pylist()[0]["cell"])
    cases = {
        # builtins.open is not on Hydra's own blocklist: instantiated, mode "w" would empty the victim
        "open": ({"_target_": "builtins.open", "file": str(victim), "mode": "w"}, "cell._target_"),
        "nested": (
            {**sim, "garment": {**sim["garment"], "_target_": "builtins.open", "file": str(victim), "mode": "w"}},
            "cell.garment._target_",
        ),
    }
    for name, (cell, where) in cases.items():
        ds = _with_logged_cell(files["ds"], tmp_path / f"ds-{name}", cell)
        assert cli(datasets_main, ["validate", ds], capsys)[0] == 0  # a well-formed dataset ...
        before = snapshot(ds, beside=False)
        line = refusal(
            datasets_main, ["label", ds, "--labeler", "oracle"], capsys, 1
        )  # ... whose oracle labelling rebuilds the logged cell
        assert (
            line
            == f"error: {ds}: refused, the logged {where}={'builtins.open'!r}: a log does not choose what is built"
            + (" (a logged cell is one of collect.cell.sim.SimCell)" if name == "open" else "")
        ), line
        assert victim.read_text() == "precious\n" and snapshot(ds, beside=False) == before

    ds = _with_logged_cell(files["ds"], tmp_path / "ds-gui", cases["open"][0], perception=False)
    server = Server(LabelSession(ds, "pick", "alice"), port=0).start()  # the page's AEP place measures the logged cell
    try:
        status, body = http(f"http://127.0.0.1:{server.port}/api/label/aep/0?u=300&v=180")
    finally:
        server.stop()
    assert status == 422 and body["detail"].endswith(
        "refused, the logged cell._target_='builtins.open': a log does not choose what is built "
        "(a logged cell is one of collect.cell.sim.SimCell)"
    ), body
    assert victim.read_text() == "precious\n"
    # LP0LP1's dataset crops at the centre of mass, measured on the logged cell: refused as it is built,
    # before any training
    from datasets.torch_data import FoldHeatmapDataset

    eid = pq.read_table(ds / S.EPISODES_FILE).to_pylist()[0]["episode_id"]
    fold = [
        {
            "episode_id": eid,
            "obs_index": 0,
            "kind": "fold",
            "u": 300.0,
            "v": 180.0,
            "u2": 320.0,
            "v2": 200.0,
            "source": "human",
            "labeler": "alice",
            "round": 0,
            "visible": True,
        }
    ]
    with pytest.raises(S.DatasetError, match=r"refused, the logged cell._target_='builtins.open'"):
        FoldHeatmapDataset(ds, labels=fold)
    assert victim.read_text() == "precious\n"
