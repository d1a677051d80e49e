import json

import pytest

from collect.recording.files import replacing, temporary_for, write_atomic


def test_write_atomic_replaces_the_file_whole(tmp_path):
    path = tmp_path / "run.json"
    write_atomic(path, json.dumps({"n": 1}))
    write_atomic(path, b'{"n": 2}')
    assert json.loads(path.read_text()) == {"n": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "table.csv"
    write_atomic(path, "a,b\n1,2\n")
    with pytest.raises(RuntimeError, match="stopped"):
        with replacing(path) as tmp:
            tmp.write_text("a,b\n3,")  # half a row, then the writer fails
            raise RuntimeError("stopped")
    assert path.read_text() == "a,b\n1,2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.csv"]


def test_the_temporary_is_hidden_beside_the_file_with_its_extension(tmp_path):
    tmp = temporary_for(tmp_path / "trial-3.mp4")
    assert tmp.parent == tmp_path and tmp.name.startswith(".") and tmp.suffix == ".mp4"
