"""The run directory, the contract every collection and evaluation run keeps on disk.

`run.json` (the run's identity: its `RunSpec`), `episodes/episode-NNNNNN.mcap` (complete episodes;
one being written is a `.part`), `crashed/` (partial or damaged files of stopped runs, kept, never
deleted) and `collect.log` (events). A directory holds one run: a second with another identity is
refused. Re-running the same command resumes: complete episodes are kept, each `.part` is moved to
`crashed/` and its episode collected again from scratch (same seed, so the same content).
"""

from __future__ import annotations

import errno
import json
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from collect.compose import current_targets
from collect.recording.files import file_sha256, temporary_for, write_atomic
from collect.recording.log import LOG_SCHEMA_VERSION, PART_SUFFIX, LogError, episode_summary

RUN_FILE = "run.json"
EPISODES_DIR = "episodes"
CRASHED_DIR = "crashed"
EVENTS_FILE = "collect.log"


class CollectError(RuntimeError):
    """A collection run that cannot start or continue; the message says why and what to do."""


@dataclass(frozen=True)
class RunSpec:
    """Everything that determines a run's episodes (its identity on disk)."""

    policy: dict  # Hydra config of the policy (with _target_)
    cell: dict  # Hydra config of the cell
    primitives: dict
    n: int
    seed: int
    episode_length: int
    stop_at_flat: bool
    split: str = "train"  # collect.recording.splits: the stream its start states are drawn from
    # sha256 of the policy's checkpoint file (`with_checkpoint_hash`): a model retrained at the same
    # path is another run. None for a policy without one, and then not in run.json.
    ckpt_sha256: str | None = None

    def to_dict(self) -> dict:
        return {
            "policy": self.policy,
            "cell": self.cell,
            "primitives": self.primitives,
            "n": self.n,
            "seed": self.seed,
            "episode_length": self.episode_length,
            "stop_at_flat": self.stop_at_flat,
            "split": self.split,
            "log_schema_version": LOG_SCHEMA_VERSION,
        } | ({} if self.ckpt_sha256 is None else {"ckpt_sha256": self.ckpt_sha256})


def with_checkpoint_hash(spec: RunSpec) -> RunSpec:
    """`spec` with its policy's checkpoint file hashed in, if it loads one that exists: resuming a
    run after a retrain in place would otherwise mix the old model's episodes with the new one's."""
    ckpt = spec.policy.get("ckpt")
    if not isinstance(ckpt, str) or not Path(ckpt).is_file():
        return spec
    return replace(spec, ckpt_sha256=file_sha256(ckpt))


def episode_name(i: int) -> str:
    return f"episode-{i:06d}.mcap"


def _differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} on disk vs {vb!r} now")
    return out


def _checkpoint_changed(out: Path, ckpt, on_disk: dict) -> str:
    then = on_disk.get("ckpt_sha256")
    why = (
        f"its {RUN_FILE} records no checkpoint hash (made by an older foldcell), so nothing tells that "
        f"{ckpt} is the model that collected its episodes"
        if then is None
        else f"its episodes were collected with another file at {ckpt} (sha256 {then[:12]}... then, "
        "another now: retrained or replaced)"
    )
    return (
        f"{out}: {why}. Refusing to resume: move that directory aside (or choose another --out) "
        "to collect with this checkpoint."
    )


class Run:
    def __init__(self, out: Path, spec: RunSpec):
        self.out = Path(out)
        self.spec = spec
        self.episodes_dir = self.out / EPISODES_DIR
        self.log_path = self.out / EVENTS_FILE

    def log(self, message: str) -> None:
        """Append a line to collect.log; a line that cannot be written (a full disk) is not the run's
        failure: the error that stops the run says what happened."""
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}"
        try:
            with open(self.log_path, "a") as f:
                f.write(line + "\n")
        except OSError:
            pass

    def prepare(self) -> dict[int, int]:
        """Create or check the run directory; returns {episode index: transitions} already complete."""
        try:
            self.episodes_dir.mkdir(parents=True, exist_ok=True)
            probe = self.out / ".write-probe"
            probe.write_bytes(b"ok")
            probe.unlink()
        except OSError as err:
            raise CollectError(
                f"{self.out}: cannot write the run directory ({err.strerror or err}); choose another --out"
            ) from err
        run_file = self.out / RUN_FILE
        wanted = self.spec.to_dict()
        if run_file.exists():
            try:
                on_disk = json.loads(run_file.read_text())
            except ValueError as err:
                raise CollectError(f"{run_file}: unreadable ({err}); this directory is not a foldcell run") from err
            on_disk = current_targets(on_disk)
            diff = _differences(on_disk, wanted)
            if diff and all(d.startswith("ckpt_sha256:") for d in diff):
                raise CollectError(_checkpoint_changed(self.out, wanted["policy"].get("ckpt"), on_disk))
            if diff:
                raise CollectError(
                    f"{self.out} holds another run's logs (its {RUN_FILE} differs: "
                    + "; ".join(diff[:8])
                    + "). Refusing to mix runs: choose another --out, or repeat that run's exact command to resume it."
                )
        else:
            if any(self.episodes_dir.iterdir()):
                raise CollectError(
                    f"{self.episodes_dir}: holds files but {run_file} is missing; refusing to mix with an unknown run"
                )
            try:
                write_atomic(run_file, json.dumps(wanted, indent=1, sort_keys=True))
            except OSError as err:
                raise CollectError(
                    f"{run_file}: cannot write it: {write_problem(err)}; fix that and re-run the same command"
                ) from err
            self.log(f"new run: n={self.spec.n} seed={self.spec.seed} policy={self.spec.policy.get('_target_')}")
        done: dict[int, int] = {}
        for part in sorted(self.episodes_dir.glob(f"*{PART_SUFFIX}")):
            # Still ends in .part, so readers treat it as the crashed episode it is.
            self._set_aside(part, f"{part.name[: -len(PART_SUFFIX)]}-{{time}}{PART_SUFFIX}", "crashed episode")
        for f in sorted(self.episodes_dir.glob("episode-*.mcap")):
            try:
                info = episode_summary(f)
                done[int(info["metadata"]["episode_index"])] = int(info["summary"]["transitions"])
            except (LogError, KeyError, ValueError) as err:
                # Damaged after it was completed (truncated, zeroed): set aside like a crashed one.
                self._set_aside(f, f"{f.stem}-unreadable-{{time}}.mcap.bad", "unreadable episode", f" ({err})")
        return done

    def _set_aside(self, path: Path, name: str, what: str, detail: str = "") -> None:
        """Move an episode file into crashed/ (kept, never deleted); its episode is re-collected."""
        crashed = self.out / CRASHED_DIR
        crashed.mkdir(exist_ok=True)
        dest = crashed / name.format(time=time.strftime("%Y%m%d-%H%M%S"))
        shutil.move(str(path), dest)
        self.log(
            f"{what} {path.name}{detail}: moved to {dest.relative_to(self.out)}; it will be re-collected from scratch"
        )
        tqdm.write(f"found {what} {path.name}: kept as {dest.relative_to(self.out)}, re-collecting it")


def write_problem(err: OSError) -> str:
    """What a failed write says to a person: a full disk by name, else the system's words."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full (no space left on device)"
    return err.strerror or str(err)


def check_run_out(out: Path) -> None:
    """`--out` is new, empty or a run directory (its run.json); anything else is refused as it is."""
    if not out.exists():
        return
    expected = f"expected a new path, an empty directory or a run directory (with {RUN_FILE}); it was left as it is"
    if not out.is_dir():
        raise CollectError(f"--out {out}: exists and is not a directory; {expected}")
    if (out / RUN_FILE).exists():
        return
    if (out / "manifest.json").exists():
        raise CollectError(
            f"--out {out}: is a dataset (manifest.json), not a run directory; collect writes episode logs: "
            "choose another --out"
        )
    ours = {
        ".lock",
        ".write-probe",
        temporary_for(Path(RUN_FILE)).name,
        EPISODES_DIR,
    }  # what a run stopped before its run.json leaves
    foreign = sorted(p.name for p in out.iterdir() if p.name not in ours)
    if foreign:
        raise CollectError(
            f"--out {out}: holds files that are not a foldcell run (no {RUN_FILE}; e.g. {foreign[0]}); {expected}"
        )


def find_resumable(root: Path, policy: str, spec: RunSpec) -> Path | None:
    """The newest unfinished `root/<policy>-*` run of exactly this spec (so a bare re-run resumes)."""
    wanted = with_checkpoint_hash(spec).to_dict()
    for run_dir in sorted(root.glob(f"{policy}-*"), reverse=True):
        try:
            if json.loads((run_dir / RUN_FILE).read_text()) != wanted:
                continue
        except (OSError, ValueError):
            continue
        log = run_dir / EVENTS_FILE
        if not (log.exists() and "complete:" in log.read_text()):
            return run_dir
    return None
