"""The one place foldcell checkpoints are read (docs/train.md).

A checkpoint file may come from anyone, so reading one must not run code or let the file choose
what is built:

- `load_checkpoint` unpickles with `torch.load(weights_only=True)`: tensors and plain containers
  only; a pickle that names any other Python object (`os.system`, ...) is refused, nothing of it runs.
- `check_metadata` accepts the `foldcell` entry only as plain settings of one of foldcell's own
  networks, picked by the recorded model NAME from `MODELS`; a `_target_` is never followed.
- `build_network` builds that class with the checked settings (`pretrained` forced to None: the
  checkpoint holds the trained weights).

Every checkpoint written by `python -m train` records `weights_sha256` (see `weights_sha256`) and the
training dataset (path, manifest hash, splits); a file whose weights no longer match is refused.
Checkpoints written before these were recorded still load, their provenance unknown.
"""

from __future__ import annotations

import hashlib
import inspect
import pickle
import re
from pathlib import Path

import torch

from collect.recording.files import file_sha256

# Model name (conf/model/<name>.yaml `name`) -> the class of train.models it builds. The only networks
# a checkpoint can ask for.
MODELS = {
    "pick_fcn": "HeatmapFCN",
    "kp_fcn": "HeatmapFCN",
    "fold_fcn": "HeatmapFCN",
    "idyn": "SiameseIDYN",
    "crl": "CoverageCRL",
}
WEIGHTS_PREFIX = "model."  # the LightningModule holds the network as `self.model`
_SETTING_TYPES = (bool, int, str, type(None))
_HEX64 = re.compile(r"[0-9a-f]{64}")


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, refused as unsafe, or of another model than needed."""


class _Refused(CheckpointError):
    """Why a checkpoint's content is refused, without the file's name: the public readers add it."""


def _error(path, why: str) -> CheckpointError:
    return CheckpointError(f"ckpt={path}: {why}")


# ---- weights ----------------------------------------------------------------------------------


def network_weights(state_dict: dict) -> dict[str, torch.Tensor]:
    """The network's own state dict out of a Lightning checkpoint's `state_dict`."""
    return {k[len(WEIGHTS_PREFIX) :]: v for k, v in state_dict.items() if k.startswith(WEIGHTS_PREFIX)}


def weights_sha256(weights: dict[str, torch.Tensor]) -> str:
    """sha256 over a network's state dict in sorted-key order: each tensor's name, dtype, shape and
    bytes. The same function hashes the weights when a checkpoint is saved and when it is loaded."""
    h = hashlib.sha256()
    for name in sorted(weights):
        t = weights[name].detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0{t.numel() * t.element_size()}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy())  # raw bytes of any dtype (bf16 has no numpy type)
    return h.hexdigest()


# ---- metadata ---------------------------------------------------------------------------------


def model_class(name: str):
    from train import models  # at call time: keeps torch out of start-up

    return getattr(models, MODELS[name])


def _targets(value, path: str):
    """(key path, value) of every `_target_` at any depth."""
    if isinstance(value, dict):
        for k, v in value.items():
            where = f"{path}.{k}"
            if k == "_target_":
                yield where, v
            yield from _targets(v, where)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _targets(v, f"{path}[{i}]")


def _allowed_types(param: inspect.Parameter) -> tuple[type, ...]:
    """The setting types a constructor parameter takes, from its default (ints, strings, booleans, null)."""
    default = param.default
    if default is inspect.Parameter.empty:
        return (bool, int, str)
    if default is None:
        return (str, type(None))  # an optional path or name (`pretrained`)
    return (type(default),)


def network_settings(meta: dict) -> dict:
    """The recorded network settings, checked against the constructor of the class the model name
    picks; raises `CheckpointError` (without the file name) naming the key path of the first setting refused."""
    cls = model_class(meta["model"])
    net = meta.get("net")
    if not isinstance(net, dict):
        raise _Refused(f"foldcell.net is a {type(net).__name__}, not the network's settings")
    settings = dict(net)
    # Checkpoints written before settings were plain name their class; accepted only when it is the
    # very class the model name picks (and even then not followed).
    if settings.get("_target_") == f"train.models.{cls.__name__}":
        del settings["_target_"]
    params = {n: p for n, p in inspect.signature(cls.__init__).parameters.items() if n != "self"}
    for key, value in settings.items():
        if not isinstance(key, str) or key not in params:
            raise _Refused(
                f"refused, foldcell.net.{key}: not a setting of {cls.__name__} (it takes {', '.join(params)})"
            )
        if isinstance(value, dict):
            raise _Refused(
                f"refused, foldcell.net.{key} is a nested dict: network settings are ints, strings, booleans or null"
            )
        allowed = _allowed_types(params[key])
        if type(value) not in allowed:  # exact types: a bool is not an int here
            names = " or ".join("null" if t is type(None) else t.__name__ for t in allowed)
            raise _Refused(f"refused, foldcell.net.{key}={value!r}: expected {names}")
    missing = [n for n, p in params.items() if p.default is inspect.Parameter.empty and n not in settings]
    if missing:
        raise _Refused(f"foldcell.net: no {', '.join(missing)} (required by {cls.__name__})")
    settings["pretrained"] = None  # the checkpoint holds the trained weights
    return settings


def check_metadata(meta) -> None:
    """Raise `CheckpointError` (without the file name) unless `meta` is a foldcell entry of plain values: a known
    model name, its network settings, the input resolution and crop, and (when recorded) the provenance fields."""
    if not isinstance(meta, dict):
        raise _Refused("not a foldcell training checkpoint (no 'foldcell' entry)")
    for where, value in _targets(meta, "foldcell"):
        if where != "foldcell.net._target_":  # that one is checked against the model name below
            raise _Refused(f"refused, {where}={value!r}: a checkpoint does not choose what is built")
    model = meta.get("model")
    if not isinstance(model, str) or model not in MODELS:
        raise _Refused(f"foldcell.model={model!r}: not a foldcell model (one of {sorted(MODELS)})")
    net = meta.get("net")
    if isinstance(net, dict) and "_target_" in net and net["_target_"] != f"train.models.{MODELS[model]}":
        raise _Refused(
            f"refused, foldcell.net._target_={net['_target_']!r}: a checkpoint does not choose what is built"
        )
    network_settings(meta)
    for key in ("resolution", "crop"):
        if type(meta.get(key)) is not int or meta[key] <= 0:
            raise _Refused(f"foldcell.{key}={meta.get(key)!r}: expected a positive int (pixels)")
    digest = meta.get("weights_sha256")
    if digest is not None and not (isinstance(digest, str) and _HEX64.fullmatch(digest)):
        raise _Refused(f"foldcell.weights_sha256={digest!r}: expected 64 hex digits")
    dataset = meta.get("dataset")
    if dataset is None:
        return
    if not isinstance(dataset, dict):
        raise _Refused(f"foldcell.dataset is a {type(dataset).__name__}: expected path, manifest_sha256 and splits")
    for key, value in dataset.items():
        if key == "splits":
            if value is not None and not (isinstance(value, list) and all(isinstance(s, str) for s in value)):
                raise _Refused(f"foldcell.dataset.splits={value!r}: expected a list of split names or null")
        elif key in ("path", "manifest_sha256"):
            if not isinstance(value, (str, type(None))):
                raise _Refused(f"foldcell.dataset.{key}={value!r}: expected a string or null")
        else:
            raise _Refused(f"foldcell.dataset.{key}: not a provenance field (path, manifest_sha256, splits)")


# ---- reading ----------------------------------------------------------------------------------

_GLOBAL = re.compile(r"GLOBAL (\S+) (?:whose module|was not an allowed)")


def _unpickling_refusal(err: Exception, head: bytes) -> str:
    """One line for a failed weights-only load, from torch's message."""
    found = _GLOBAL.search(str(err))
    if found:
        name = found.group(1)
        module, _, attr = name.rpartition(".")
        if module in ("posix", "nt"):
            name = f"os.{attr}"  # the os functions live in posix / nt; os is the name people know
        return f"refused, it holds code (pickle global {name})"
    if not head.startswith(b"PK"):
        return "not a torch checkpoint (its bytes are neither a torch zip archive nor a pickle)"
    return f"a damaged torch archive ({_last_line(err)})"


def _last_line(err: Exception) -> str:
    lines = [
        line.strip()
        for line in str(err).splitlines()
        if line.strip() and not line.startswith("Check the documentation")
    ]
    return (lines[-1] if lines else type(err).__name__)[:200]


def _read(path: Path) -> dict:
    if not path.is_file():
        raise _Refused("no such checkpoint file")
    size = path.stat().st_size
    if size == 0:
        raise _Refused("an empty file (0 bytes), not a checkpoint")
    with open(path, "rb") as f:
        head = f.read(4)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise _Refused(_unpickling_refusal(err, head)) from None
    except EOFError:
        raise _Refused(f"truncated ({size} bytes: the file ends part way through its pickle)") from None
    except RuntimeError as err:
        if head.startswith(b"PK") and "central directory" in str(err):
            raise _Refused(f"truncated or damaged ({size} bytes: a torch zip archive without its end)") from None
        raise _Refused(f"not a readable checkpoint ({str(err).splitlines()[0][:200]})") from None
    except Exception as err:  # noqa: BLE001 - anything else torch cannot read is the same finding
        raise _Refused(
            f"not a readable checkpoint ({type(err).__name__}: {str(err).splitlines()[0][:200] if str(err) else ''})"
        ) from None
    if not isinstance(state, dict) or not isinstance(state.get("foldcell"), dict):
        raise _Refused("not a foldcell training checkpoint (no 'foldcell' entry)")
    check_metadata(state["foldcell"])
    weights = state.get("state_dict")
    if not isinstance(weights, dict) or not weights:
        raise _Refused("no network weights (no 'state_dict')")
    bad = next((k for k, v in weights.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)), None)
    if bad is not None:
        raise _Refused(f"state_dict[{bad!r}] is not a tensor")
    recorded = state["foldcell"].get("weights_sha256")
    if recorded is not None and weights_sha256(network_weights(weights)) != recorded:
        raise _Refused("refused, its weights do not match its recorded weights_sha256 (corrupted or edited)")
    return state


def load_checkpoint(path: str | Path) -> dict:
    """A foldcell checkpoint read without running code, its `foldcell` entry checked and its weights
    matched against their recorded hash; `CheckpointError` (one line naming the file) otherwise."""
    try:
        return _read(Path(path))
    except _Refused as why:
        raise _error(path, str(why)) from None


def build_network(meta: dict, path: str | Path | None = None) -> torch.nn.Module:
    """The network of a checked `foldcell` entry, built from foldcell's own classes only (random
    weights: load the checkpoint's into it)."""
    from train.models import ModelError  # at call time: keeps torch out of start-up

    try:
        check_metadata(meta)
        settings = network_settings(meta)
        return model_class(meta["model"])(**settings)
    except (_Refused, ModelError) as why:
        raise (_error(path, str(why)) if path is not None else CheckpointError(str(why))) from None


def load_trained_network(path: str | Path, expected: tuple[str, ...]) -> tuple[torch.nn.Module, dict]:
    """The trained network of a checkpoint (one of the `expected` models), in eval mode, and its metadata."""
    state = load_checkpoint(path)
    meta = state["foldcell"]
    if meta["model"] not in expected:
        raise _error(path, f"a {meta['model']!r} checkpoint; this policy needs one of {list(expected)}")
    net = build_network(meta, path)
    try:
        net.load_state_dict(network_weights(state["state_dict"]))
    except RuntimeError as err:
        raise _error(
            path, f"its weights do not fit its recorded network settings ({str(err).splitlines()[0][:200]})"
        ) from None
    return net.eval(), meta


def provenance(path: str | Path) -> dict:
    """What a checkpoint says it is, read safely without building anything: `weights_sha256` (the
    recorded one, else computed from the weights), `dataset_sha256` and `splits` of the training
    dataset (None when unknown: checkpoints written before they were recorded) and `file_sha256`."""
    state = load_checkpoint(path)
    meta = state["foldcell"]
    dataset = meta.get("dataset") or {}
    return {
        "weights_sha256": meta.get("weights_sha256") or weights_sha256(network_weights(state["state_dict"])),
        "dataset_sha256": dataset.get("manifest_sha256"),
        "splits": dataset.get("splits"),
        "file_sha256": file_sha256(path),
    }


def best_val_loss(state: dict) -> float | None:
    """The best monitored score that Lightning's ModelCheckpoint recorded in the checkpoint."""
    for key, value in (state.get("callbacks") or {}).items():
        if isinstance(key, str) and key.startswith("ModelCheckpoint") and isinstance(value, dict):
            score = value.get("best_model_score")
            if isinstance(score, torch.Tensor) and score.numel() == 1:
                return float(score)
            if isinstance(score, (int, float)):
                return float(score)
    return None
