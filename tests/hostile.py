"""Helpers of the hostile-input tests (tests/*/test_hostile_inputs_*.py): a command line run in
this process and its one refusal line, byte snapshots of what must stay untouched, a read-only
directory that holds even for root, a simulated full disk, and a checkpoint of another model."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import os
import re
from pathlib import Path

# A progress bar's line (tqdm): "build: 0%|   | 0/1 [00:00<?, ?episode/s]". Progress, not a message.
_BAR = re.compile(r"\[\d+:\d+(?::\d+)?(?:<[^,\]]*)?, [^\]]*\]\s*$")


def shown_lines(text: str) -> list[str]:
    """The non-empty lines a terminal shows of `text` (each line's last carriage-return segment),
    progress bars left out."""
    lines = [line.rsplit("\r", 1)[-1].strip() for line in text.split("\n")]
    return [line for line in lines if line and not _BAR.search(line)]


def cli(main, argv: list, capsys) -> tuple[int, str, str]:
    """`main(argv)` as its command line runs it: (exit status, stdout, stderr). argparse's exits and
    a SystemExit carrying a message (printed to stderr, status 1, as Python does) included."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as stop:
        code = stop.code
        if isinstance(code, str):
            print(code, file=__import__("sys").stderr)
            code = 1
    out, err = capsys.readouterr()
    return (0 if code is None else code), out, err


def refusal(main, argv: list, capsys, code: int | None = None) -> str:
    """Run `main(argv)`: a non-zero exit (`code` if given), no traceback, exactly one line on stderr,
    which is returned."""
    got, out, err = cli(main, argv, capsys)
    assert got != 0, (argv, out, err)
    if code is not None:
        assert got == code, (argv, got, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    lines = shown_lines(err)
    assert len(lines) == 1, (argv, err)
    return lines[0]


def snapshot(root: Path, beside: bool = True) -> dict:
    """Every file under `root` (or `root` itself) by its bytes' sha256 and mode, and (`beside`) the
    names beside it: equal snapshots mean nothing was written, moved, added or removed. (A writer's
    lock file beside a dataset, `.NAME.lock`, is the one name `beside=False` leaves out.)"""
    root = Path(root)

    def entry(p: Path):
        st = p.lstat()
        return (st.st_mode, hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None)

    shot = {
        "siblings": sorted(p.name for p in root.parent.iterdir()) if beside else None,
        ".": entry(root) if root.exists() else None,
    }
    if root.is_dir():
        shot.update({str(p.relative_to(root)): entry(p) for p in sorted(root.rglob("*"))})
    return shot


# ---- a read-only directory, for root too ---------------------------------------------------------


class _CapHeader(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _CapData(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32), ("inheritable", ctypes.c_uint32)]


_CAP_V3 = 0x20080522
_CAP_DAC = (1 << 1) | (1 << 2)  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH: what lets root write where the mode says no


def _capabilities(change=None) -> int:
    libc = ctypes.CDLL(None, use_errno=True)
    header, data = _CapHeader(_CAP_V3, 0), (_CapData * 2)()
    if libc.capget(ctypes.byref(header), data) != 0:
        raise OSError(ctypes.get_errno(), "capget")
    before = data[0].effective
    if change is not None:
        data[0].effective = change(before)
        if libc.capset(ctypes.byref(header), data) != 0:
            raise OSError(ctypes.get_errno(), "capset")
    return before


@contextlib.contextmanager
def read_only(directory: Path):
    """`directory` made read-only (mode 0555) for the block. As root, whom the mode does not stop,
    this thread also drops the capabilities that override it (Linux capabilities are per thread;
    they are raised again after), so a write there fails with EACCES as it would for anyone."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    mode = directory.stat().st_mode
    os.chmod(directory, 0o555)
    saved = _capabilities(lambda eff: eff & ~_CAP_DAC) if os.geteuid() == 0 else None
    try:
        probe = directory / ".probe"
        try:
            probe.write_bytes(b"")
        except PermissionError:
            pass
        else:
            probe.unlink()
            raise AssertionError(f"{directory}: still writable; the read-only directory could not be made")
        yield directory
    finally:
        if saved is not None:
            _capabilities(lambda eff: saved)
        os.chmod(directory, mode)


def disk_full(*args, **kwargs):
    """A write on a full disk: what the OS raises, naming the file (patched in for the function that
    writes, whose first path argument is the file)."""
    where = next((str(a) for a in args if isinstance(a, (str, Path))), None)
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), where)


# ---- checkpoints ---------------------------------------------------------------------------------


def kp_checkpoint(path: Path) -> Path:
    """A KP (kp_fcn) checkpoint as `python -m train model=kp_fcn` writes one (real torch.save of a real
    HeatmapFCN's weights, its foldcell entry and weights hash), untrained: the wrong model for LP0AP1."""
    import torch

    from train.checkpoints import weights_sha256
    from train.models import HeatmapFCN

    torch.manual_seed(0)
    weights = HeatmapFCN(3, "resnet18").state_dict()
    meta = {
        "model": "kp_fcn",
        "net": {"out_channels": 3, "backbone": "resnet18", "pretrained": None},
        "resolution": 64,
        "crop": 360,
        "weights_sha256": weights_sha256(weights),
    }
    torch.save({"state_dict": {f"model.{k}": v for k, v in weights.items()}, "foldcell": meta}, path)
    return path


def damaged_copies(path: Path, out: Path) -> dict[str, Path]:
    """Beside a real file: its first half (`truncated`), as many random bytes (`random`) and an empty
    file (`empty`), each with its extension."""
    import numpy as np

    data = Path(path).read_bytes()
    out.mkdir(parents=True, exist_ok=True)
    files = {"truncated": data[: len(data) // 2], "random": np.random.default_rng(7).bytes(len(data)), "empty": b""}
    made = {}
    for name, content in files.items():
        made[name] = out / f"{name}{Path(path).suffix}"
        made[name].write_bytes(content)
    return made
