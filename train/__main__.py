"""`python -m train [overrides]` (Hydra): one run, or a sweep with `-m`.
`python -m train inspect PATH`: what a checkpoint records, read safely (docs/train.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import hydra
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig

from collect.paths import conf_dir

CONF = str(conf_dir())
# Hydra's own flags that take a value (the value is not an override).
_VALUE_FLAGS = {"--cfg", "-c", "--package", "-p", "--info", "-i", "--experimental-rerun"}
_SHOW_FLAGS = {"--cfg", "-c", "--info", "-i", "--shell-completion", "-sc"}  # Hydra prints something and runs no job
_OWN_CONFIG_FLAGS = (
    "--config-path",
    "-cp",
    "--config-name",
    "-cn",
    "--config-dir",
    "-cd",
    "--help",
    "-h",
    "--hydra-help",
    "--version",
    "--shell-completion",
    "-sc",
    "--experimental-rerun",
)


@hydra.main(config_path=CONF, config_name="train", version_base="1.3")
def run_job(cfg: DictConfig) -> float | None:
    """One job of Hydra's (a run, or each of a sweep's): train, then print the best checkpoint."""
    from train.config import TrainError, check_config  # at call time: keeps pyarrow out of start-up

    try:
        check_config(cfg)  # before train.run loads torch and Lightning: a bad config is refused at once
        from train.run import fit  # at call time: keeps cv2, lightning, pyarrow out of start-up

        result = fit(cfg, Path(HydraConfig.get().runtime.output_dir))
    except TrainError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except OSError as err:  # a write of the run (its config, a checkpoint) failed: a full disk, permissions
        from collect.recording.run_dir import write_problem  # at call time: keeps cv2, mcap out of start-up

        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        print(
            f"error: {where}{write_problem(err)}; fix that and re-run the same command "
            "(a stopped run resumes from its last.ckpt)",
            file=sys.stderr,
        )
        sys.exit(1)
    if result.get("validation") == "none":
        print(f"{result['model']}: trained without validation (no validation episode) -> {result['best_checkpoint']}")
        return None
    print(f"{result['model']}: best val_loss {result['best_val_loss']} -> {result['best_checkpoint']}")
    return result["best_val_loss"]


def overrides_of(argv: list[str]) -> list[str] | None:
    """The key=value overrides of a command line; None when it names its own config or asks for help."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a.split("=", 1)[0] in _OWN_CONFIG_FLAGS:
            return None
        if a in _VALUE_FLAGS:
            skip = True
        elif not a.startswith("-"):
            out.append(a)
    return out


def quote_values(argv: list[str]) -> list[str]:
    """The command line with each override whose value holds non-ASCII characters (a path such as
    data.path=/data/dätä, hydra.run.dir=runs/ü) quoted: Hydra's grammar takes only ASCII unquoted,
    and such a value can only mean the string it is. `inspect`'s arguments are not overrides."""
    from train.config import hydra_value  # at call time: keeps pyarrow out of start-up

    if argv[:1] == ["inspect"]:
        return list(argv)
    out = []
    for a in argv:
        key, eq, value = a.partition("=")
        if eq and key and not a.startswith("-") and not value.isascii() and value[:1] not in ("'", '"'):
            a = f"{key}={hydra_value(value)}"
        out.append(a)
    return out


def override_error(argv: list[str]) -> str | None:
    """Compose the train config with the command line's overrides (a sweep's first value of each)
    and return Hydra's refusal as one line: an unknown key, an unknown config, a malformed override."""
    return _compose(argv)[1]


def _compose(argv: list[str]):
    """(the train config the command line composes (a sweep's first value of each), None) or
    (None, Hydra's refusal in one line); (None, None) when it names its own config or asks for help."""
    overrides = overrides_of(argv)
    if overrides is None:
        return None, None

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception as err:  # noqa: BLE001 - Hydra's parse error names the override
        return None, one_line(err)
    plain = []
    for o in parsed:
        if o.is_hydra_override():
            continue  # Hydra's own settings (launcher, run dir): Hydra checks them
        if o.is_sweep_override():
            first = next(iter(o.sweep_string_iterator()), None)
            plain.append(f"{o.get_key_element()}={first}" if first is not None else o.input_line)
        else:
            plain.append(o.input_line)
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=CONF, version_base="1.3"):
            return compose(config_name="train", overrides=plain), None
    except Exception as err:  # noqa: BLE001
        return None, one_line(err)
    finally:
        GlobalHydra.instance().clear()


def run_dir_error(argv: list[str]) -> str | None:
    """The run directory named on the command line (hydra.run.dir, or hydra.sweep.dir with -m),
    created now, as Hydra would a moment later: a path that is a file, or where nothing can be
    created, is refused in one line instead of Hydra's traceback."""

    key = "hydra.sweep.dir" if any(a in ("-m", "--multirun") for a in argv) else "hydra.run.dir"
    given = [a for a in argv if a.split("=", 1)[0] == key]
    if not given:
        return None
    try:
        value = OverridesParser.create().parse_overrides(given[-1:])[0].value()
    except Exception:  # noqa: BLE001 - Hydra refuses it with its own message
        return None
    if not isinstance(value, str) or "${" in value:
        return None
    path = Path(value)
    if path.exists() and not path.is_dir():
        return f"{key}={path}: exists and is not a directory; expected a new or a run directory"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return f"{key}={path}: cannot create the directory ({err.strerror or err}); choose another {key}"
    return None


def precheck(argv: list[str]) -> int | None:
    """What `python -m train ARGV` does before Hydra runs: `inspect` (its exit status), or the
    refusal of a bad command line (an override Hydra refuses: 2; a config `check_config` refuses:
    1; a run directory that cannot be: 2), one line on stderr before anything is written. None:
    the command goes on to Hydra (which checks each job of a sweep again)."""
    if argv[:1] == ["inspect"]:  # a subcommand, before Hydra reads the command line as overrides
        return inspect_main(argv[1:])
    argv = quote_values(argv)
    cfg, problem = _compose(argv)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if cfg is not None and not any(
        a.split("=", 1)[0] in _SHOW_FLAGS for a in argv
    ):  # --cfg job shows a config, runs none
        from train.config import TrainError, check_config  # at call time: keeps pyarrow out of start-up

        try:
            check_config(cfg)
        except TrainError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
    problem = run_dir_error(argv)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    return None


def inspect_main(argv: list[str]) -> int:
    """`python -m train inspect PATH [--json]`: a checkpoint's model, settings and provenance, read with
    `train.checkpoints` (no code from the file runs, nothing is built); a refused file: one line, exit 2."""

    parser = argparse.ArgumentParser(
        prog="python -m train inspect", description="print what a foldcell checkpoint records, read safely"
    )
    parser.add_argument("path", type=Path, help="a checkpoint (.ckpt) written by python -m train")
    parser.add_argument("--json", action="store_true", help="also print the figures as JSON")
    args = parser.parse_args(argv)
    from train.checkpoints import (  # at call time: keeps torch out of start-up
        CheckpointError,
        best_val_loss,
        file_sha256,
        load_checkpoint,
        network_weights,
        weights_sha256,
    )

    try:
        state = load_checkpoint(args.path)
    except CheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    meta = state["foldcell"]
    dataset = meta.get("dataset") or {}
    recorded = meta.get("weights_sha256")
    report = {
        "checkpoint": str(args.path),
        "model": meta["model"],
        "net": {k: v for k, v in meta["net"].items() if k != "_target_"},  # an old file's class name: never followed
        "resolution": meta["resolution"],
        "crop": meta["crop"],
        "dataset": {
            "path": dataset.get("path"),
            "manifest_sha256": dataset.get("manifest_sha256"),
            "splits": dataset.get("splits"),
        },
        "epoch": state.get("epoch"),
        "global_step": state.get("global_step"),
        "best_val_loss": best_val_loss(state),
        "weights_sha256": recorded or weights_sha256(network_weights(state["state_dict"])),
        "weights_sha256_recorded": recorded is not None,
        "file_sha256": file_sha256(args.path),
    }

    def known(value) -> str:
        return "unknown (not recorded)" if value is None else str(value)

    lines = [
        ("checkpoint", report["checkpoint"]),
        ("model", report["model"]),
        ("network", " ".join(f"{k}={v}" for k, v in report["net"].items())),
        ("resolution", f"{report['resolution']} px (model input side)"),
        ("crop", f"{report['crop']} px (of the camera image)"),
        ("dataset", known(dataset.get("path"))),
        ("  manifest", known(dataset.get("manifest_sha256"))),
        ("  splits", known(None if dataset.get("splits") is None else ", ".join(dataset["splits"]) or "none")),
        ("epoch", f"{known(report['epoch'])} (global step {known(report['global_step'])})"),
        ("best val_loss", known(report["best_val_loss"])),
        ("weights_sha256", report["weights_sha256"] + ("" if recorded else " (computed: the file records none)")),
        ("file_sha256", report["file_sha256"]),
    ]
    print("\n".join(f"{k:15s} {v}" for k, v in lines))
    if args.json:
        print(json.dumps(report))
    return 0


def one_line(err: BaseException) -> str:
    from collect.compose import hydra_error_line  # at call time: keeps cv2 out of start-up

    return hydra_error_line(err, "`python -m train --cfg job` shows the keys", "the train config")


def main(argv: list[str] | None = None) -> int:
    """`python -m train ARGV`: `inspect`, or the refusals of a bad command line, then Hydra's job(s)."""
    argv = quote_values(sys.argv[1:] if argv is None else list(argv))
    code = precheck(argv)
    if code is not None:
        return code
    sys.argv[1:] = argv  # what Hydra reads
    run_job()
    return 0


if __name__ == "__main__":
    sys.exit(main())
