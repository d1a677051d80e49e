"""PyTorch datasets over a dataset directory, one per model of the paper.

| class                     | model   | input                          | target                                    |
| ------------------------- | ------- | ------------------------------ | ----------------------------------------- |
| `PickHeatmapDataset`      | LP0AP1  | o_t, 320x320 centre crop       | \
1 heatmap: a Gaussian (sigma 8 px) at every pick label, max-combined |
| `KeypointHeatmapDataset`  | KP      | o_t, 320x320 centre crop       | \
3 heatmaps: collar (<= 1), sleeves (<= 2), base corners (<= 2), visible labels only |
| `FoldHeatmapDataset`      | LP0LP1  | o_t, 320x320 crop at the garment's centre of mass | \
2 heatmaps: fold pick, fold place; x20 augmented |
| `InverseDynamicsDataset`  | IDYN    | o_t and o_t+1, 360x360 centre crops | \
action (p0u, p0v, p1u, p1v) in [0, 1] of the crop |
| `CoverageDynamicsDataset` | CRL     | o_t, 360x360 centre crop; action as IDYN | \
coverage_after - coverage_before (flat-shirt fractions), clipped to [-1, 1] |

Each item is a dict of tensors: images CHW RGB uint8 (`image`, or `obs`/`next`; `as_float` makes
them float32 in [0, 1], which the training modules do after the batch reaches the device: a
quarter of the bytes through worker queues and host-to-GPU copies), float32 heatmaps CHW in
[0, 1] (`heatmap`), `action` (4,), `delta` (1,).

Crops. The observation is 640x360. The 320x320 crop is the centre one, columns 160..479 and rows
20..339 (the paper: "we center-crop the input images to 320 x 320"); the 360x360 crop is columns
140..499, all rows (the paper: "center cropped to 360 x 360"; its code takes columns 150..509).
LP0LP1 crops 320x320 around the visual centre of mass of o_t, shifted to stay inside the image
(the paper: "without crossing the workspace bounds"; the workcell image is the workspace here).

Options, common to all: `augment` (the paper's geometric augmentations, `datasets.augment`: LP0AP1's
for pick and keypoint heatmaps, LP0LP1's for fold, the public code's mild set for IDYN / CRL),
`seed` (augmentation i of epoch e is drawn from numpy's Generator seeded with (seed, e, i); call
`set_epoch(e)` each epoch, as with `DistributedSampler` — it reaches running workers too),
`resolution` (the output side, e.g. 128 for CPU runs: the crop is resized to it and every target
with it — points are mapped by the same matrix, the Gaussian sigma scales by resolution / crop).
Crop, augmentation and resize are one affine matrix per sample, so image and targets cannot drift.

Heatmap labels whose transformed point leaves the output are dropped (their Gaussian is not drawn);
an action point that the augmentation would take out of the crop makes it be drawn again (up to 20
times, then none is applied), so IDYN's actions always stay in the crop (CRL's `outside='clip'`
clips instead).

Loading. Construction reads only the small columns (ids, actions, coverage) and the labels.
PNG bytes are read on first use in the process that uses them — a DataLoader worker — one episode
file column at a time (one row group), kept in a per-process LRU cache (`cache_mb`), and decoded
there, so the main process never reads or decodes an image when num_workers > 0. PNG decoding is
most of a sample's cost (see `python -m datasets.bench_loading`); `decoded_cache_mb` > 0 also keeps
decoded images per process, for small labelled sets trained for many epochs.
"""

from __future__ import annotations

import collections
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from torch.utils.data import Dataset, default_collate, get_worker_info

from collect.cell import perception
from collect.cell.config import ConfigError
from collect.cell.garment import KEYPOINT_CLASSES
from collect.compose import logged_cell_config, make_cell
from collect.recording.log import LogError, decode_png
from datasets import augment as A
from datasets import schema as S
from datasets.build import load_manifest

HEATMAP_CROP = 320  # LP0AP1, KP, LP0LP1 input side
DYNAMICS_CROP = 360  # IDYN, CRL input side
HEATMAP_SIGMA_PX = 8.0  # "Gaussian distributions (sigma = 8 pixels) around each labeled pick point"
KEYPOINT_CAPS = (1, 2, 2)  # collar, sleeves, base corners: at most this many points per class
# CRL's target (the paper: "the delta coverage values are normalized to [-1, 1]"): by default
# coverage_after - coverage_before, the logged coverages being fractions of the flat shirt's mask
# (47,000 px in the sim, the paper's figure), clipped to [-1, 1]; a change can exceed 1 only if the
# garment covers more than its flat area. The public code divides the pixel change by 50,000
# instead: `coverage_scale_px=PAPER_CODE_COVERAGE_SCALE_PX` gives that.
PAPER_CODE_COVERAGE_SCALE_PX = 50_000.0
MAX_AUGMENT_TRIES = 20

_META_COLUMNS = [
    "episode_id",
    "step",
    "height",
    "width",
    "pick_u",
    "pick_v",
    "place_u",
    "place_v",
    "coverage_before",
    "coverage_after",
    "coverage_before_px",
    "coverage_after_px",
]
_cv2_threads_set = False


def single_threaded_opencv() -> None:
    """OpenCV runs one thread in this process (once): DataLoader workers are the parallelism, and a
    forked worker deadlocks in OpenCV's thread pool if its parent had started it (measured: a hang in
    `cv2.setNumThreads` in the child). Datasets call this at construction, before any fork."""
    global _cv2_threads_set
    if not _cv2_threads_set:
        cv2.setNumThreads(1)
        _cv2_threads_set = True


def worker_init_fn(worker_id: int) -> None:  # noqa: ARG001 (DataLoader's signature)
    """For DataLoader(worker_init_fn=...): a no-op in forked workers (inherited), sets up spawned ones."""
    single_threaded_opencv()


# --- the dataset directory --------------------------------------------------------------------


def read_columns(file: Path, columns: list[str]) -> pa.Table:
    """Columns of one Parquet file, in this thread. `ParquetFile.read`, not `pq.read_table`: the
    latter's dataset layer costs 1.5-3.5 ms a call, most of a random sample's read; an open
    `OSFile`, not a path, which pyarrow would first resolve to a filesystem (measured)."""
    with pa.OSFile(str(file)) as source, pq.ParquetFile(source) as f:
        return f.read(columns=list(columns), use_threads=False)


class _Index:
    """Episodes of a dataset directory and the small per-transition columns, no image bytes."""

    def __init__(self, root: Path):
        self.root = Path(root)
        tdir = self.root / S.TRANSITIONS_DIR
        if not tdir.is_dir():
            raise S.DatasetError(
                f"{self.root}: not a dataset (no {S.TRANSITIONS_DIR}/ directory); "
                "build one with `python -m datasets build`"
            )
        self.files: dict[str, Path] = {}
        self.rows: dict[str, int] = {}
        self.meta: dict[str, dict[str, list]] = {}
        for f in sorted(tdir.glob("*.parquet")):
            t = read_columns(f, _META_COLUMNS)
            if t.num_rows == 0:
                continue
            eid = t.column("episode_id")[0].as_py()
            self.files[eid], self.rows[eid] = f, t.num_rows
            self.meta[eid] = t.to_pydict()
        if not self.files:
            raise S.DatasetError(f"{self.root}: no transitions in {tdir}")
        self.content = self._content_hashes()
        self._perception: dict[str, perception.GarmentPerception] | None = None

    def perception(self, eid: str) -> perception.GarmentPerception:
        """How episode `eid`'s camera saw the garment: as its log recorded it (episodes.parquet),
        or, for a log from before foldcell recorded it, measured on a cell rebuilt from the logged
        cell config (once per config)."""
        if self._perception is None:
            names = pq.read_schema(self.root / S.EPISODES_FILE).names
            t = pq.read_table(
                self.root / S.EPISODES_FILE, columns=[c for c in ("episode_id", "cell", "perception") if c in names]
            )
            self._perception, measured = {}, {}
            for r in t.to_pylist():
                if r.get("perception"):
                    self._perception[r["episode_id"]] = perception.GarmentPerception.from_dict(
                        json.loads(r["perception"])
                    )
                elif r.get("cell"):
                    if r["cell"] not in measured:
                        try:
                            config = logged_cell_config(json.loads(r["cell"]))
                        except ConfigError as err:  # a cell config that names another class: refused, not built
                            raise S.DatasetError(
                                f"{self.root / S.EPISODES_FILE}: episode {r['episode_id']}: {err}"
                            ) from None
                        with make_cell(config) as cell:
                            measured[r["cell"]] = cell.perception
                    self._perception[r["episode_id"]] = measured[r["cell"]]
        if eid not in self._perception:
            raise S.DatasetError(
                f"{self.root}: episode {eid} has neither a recorded perception nor a cell config to measure one on"
            )
        return self._perception[eid]

    def _content_hashes(self) -> dict[str, str] | None:
        """Each episode's content hash from the manifest, or None where one is missing (a dataset
        built before foldcell recorded them: episodes are then ordered by their ids)."""
        manifest = load_manifest(self.root)  # an unreadable one is refused, naming the file
        if manifest is None:
            return None
        content = {s.get("episode_id"): s.get("content_sha256") for s in manifest["sources"]}
        return content if all(isinstance(content.get(e), str) for e in self.files) else None

    def episode_key(self, eid: str) -> tuple[str, str]:
        """What orders and splits episodes: their content first, so that the same episodes logged at
        another commit (other log bytes, other ids) give the same items in the same order."""
        return ((self.content or {}).get(eid, eid), eid)

    def observations(self, eid: str) -> int:
        return self.rows[eid] + 1

    def image_size(self, eid: str) -> tuple[int, int]:
        m = self.meta[eid]
        return int(m["width"][0]), int(m["height"][0])


class _LRU:
    """A least-recently-used map bounded by the bytes of its values (`.nbytes`); keeps at least one."""

    def __init__(self, limit_mb: float):
        self.limit = int(limit_mb * 2**20)
        self.items: collections.OrderedDict = collections.OrderedDict()
        self.size = 0

    def get(self, key):
        value = self.items.get(key)
        if value is not None:
            self.items.move_to_end(key)
        return value

    def put(self, key, value) -> None:
        if self.limit <= 0:
            return
        self.items[key] = value
        self.size += value.nbytes
        while self.size > self.limit and len(self.items) > 1:
            _, old = self.items.popitem(last=False)
            self.size -= old.nbytes


class _PngStore:
    """Per-process cache of episode PNG columns; observation k is obs_rgb[k], or next_rgb[-1] for the last."""

    def __init__(self, cache_mb: float):
        self.cache = _LRU(max(cache_mb, 1e-6))

    def _column(self, file: Path, column: str) -> pa.Array:
        key = (str(file), column)
        arr = self.cache.get(key)
        if arr is None:
            arr = read_columns(file, [column]).column(0).combine_chunks()
            if column == "next_rgb":  # only the final observation is needed from it
                arr = pa.array([arr[len(arr) - 1].as_py()], pa.binary())
            self.cache.put(key, arr)
        return arr

    def png(self, file: Path, rows: int, k: int) -> bytes:
        if k < rows:
            return self._column(file, "obs_rgb")[k].as_py()
        return self._column(file, "next_rgb")[0].as_py()


def collate(batch: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """DataLoader collate_fn: `default_collate` in a worker (it writes into shared memory there, one
    torch thread), numpy stacking in the main process (num_workers=0), where torch's intra-op
    threads made stacking 6x slower than the whole sample on this busy 2-core machine."""
    if get_worker_info() is not None:
        return default_collate(batch)
    return {k: torch.from_numpy(np.stack([b[k].numpy() for b in batch])) for k in batch[0]}


def view_matrix(origin: tuple[int, int], crop_side: int, resolution: int, aug: np.ndarray | None = None) -> np.ndarray:
    """Image pixel -> model pixel: crop at `origin`, then `aug` (about the crop), then resize to
    `resolution`. The one geometry of training and of the policies that run the trained models."""
    m = A.crop(*origin)
    if aug is not None:
        m = aug @ m
    if resolution != crop_side:
        m = A.resize(resolution / crop_side, resolution / crop_side) @ m
    return m


def points_to_unit(q: np.ndarray, resolution: int) -> np.ndarray:
    """Model pixels (pixel centres at integers) -> [0, 1] of the model input (0 and 1 its edges)."""
    return np.clip((np.asarray(q, np.float64) + 0.5) / resolution, 0.0, 1.0)


def unit_to_points(a: np.ndarray, resolution: int) -> np.ndarray:
    return np.asarray(a, np.float64) * resolution - 0.5


def com_crop_origin(mask: np.ndarray, side: int) -> tuple[int, int]:
    """Top-left of the side x side crop centred on the garment mask's visual centre of mass, shifted
    to stay inside the image (LP0LP1's crop); the centre crop when no garment is seen."""
    h, w = mask.shape[:2]
    com = perception.center_of_mass(mask)
    if com is None:
        return A.center_crop_origin(w, h, side)
    half = side // 2
    return int(np.clip(round(com[0]) - half, 0, w - side)), int(np.clip(round(com[1]) - half, 0, h - side))


def to_chw(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> uint8 (3, H, W) RGB."""
    # numpy, not torch ops: torch's intra-op threads cost 40x here on a busy 2-core machine
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))


def as_float(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The batch with its uint8 images as float32 in [0, 1] (on whatever device they are)."""
    return {k: v.float().div_(255.0) if v.dtype == torch.uint8 else v for k, v in batch.items()}


def gaussian_heatmap(points: np.ndarray, side: int, sigma: float) -> np.ndarray:
    """(side, side) float32: the max over `points` (N, 2) of exp(-d^2 / 2 sigma^2); zeros for none.

    Each Gaussian is drawn within 6 sigma of its centre (beyond, it is below 2e-8): the same
    values, a tenth of the work at sigma = 8 px.
    """
    out = np.zeros((side, side), np.float32)
    r = 6.0 * sigma
    for u, v in np.asarray(points, np.float64).reshape(-1, 2):
        x0, x1 = max(0, math.floor(u - r)), min(side, math.ceil(u + r) + 1)
        y0, y1 = max(0, math.floor(v - r)), min(side, math.ceil(v + r) + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        gx = np.exp(-((np.arange(x0, x1) - u) ** 2) / (2 * sigma * sigma)).astype(np.float32)
        gy = np.exp(-((np.arange(y0, y1) - v) ** 2) / (2 * sigma * sigma)).astype(np.float32)
        win = out[y0:y1, x0:x1]
        np.maximum(win, np.outer(gy, gx), out=win)
    return out


def read_labels(
    root: Path, kind: str, labels: pa.Table | list[dict] | None = None, sources=None, max_round: int | None = None
) -> pa.Table:
    """The rows of `kind` from `root/labels/*.parquet` (or from `labels` if given), filtered."""
    root = Path(root)
    if labels is not None:
        table = labels if isinstance(labels, pa.Table) else pa.Table.from_pylist(labels, schema=S.LABELS)
        where = "the labels given"
    else:
        files = sorted((root / S.LABELS_DIR).glob("*.parquet"))
        tables = []
        for f in files:
            t = pq.read_table(f)
            missing = [c for c in S.LABELS.names if c not in t.column_names]
            if missing:
                raise S.DatasetError(f"{f}: not a label file (missing columns {missing})")
            tables.append(t.select(S.LABELS.names).cast(S.LABELS))
        table = pa.concat_tables(tables) if tables else S.LABELS.empty_table()
        where = f"{root / S.LABELS_DIR}/ ({len(files)} file(s))"
    table = table.filter(pc.equal(table.column("kind"), kind))
    if sources is not None:
        table = table.filter(pc.is_in(table.column("source"), pa.array(list(sources), pa.string())))
    if max_round is not None:
        table = table.filter(pc.less_equal(table.column("round"), max_round))
    if table.num_rows == 0:
        extra = "" if sources is None and max_round is None else f" (sources {sources}, rounds <= {max_round})"
        raise S.DatasetError(f"{root}: no kind='{kind}' labels{extra} in {where}; this model needs them")
    return table


class _SharedEpoch:
    """The epoch number in shared memory, so `set_epoch` in the main process reaches forked workers."""

    def __init__(self):
        self.t = torch.zeros(1, dtype=torch.int64)
        try:
            self.t.share_memory_()
        except RuntimeError:  # no shared memory: set_epoch then only reaches workers started afterwards
            pass

    def get(self) -> int:
        return int(self.t[0])

    def set(self, e: int) -> None:
        self.t[0] = int(e)


class _Base(Dataset):
    crop_side = HEATMAP_CROP
    default_augmentation = A.LP0AP1

    def __init__(
        self,
        root,
        augment: bool = False,
        seed: int = 0,
        resolution: int | None = None,
        augmentation: A.Augmentation | None = None,
        cache_mb: float = 512.0,
        decoded_cache_mb: float = 0.0,
    ):
        single_threaded_opencv()
        self.root = Path(root)
        self.index = _Index(self.root)
        self.augment = bool(augment)
        self.augmentation = augmentation or self.default_augmentation
        self.seed = int(seed)
        self.resolution = int(resolution or self.crop_side)
        if self.resolution < 8:
            raise ValueError(f"resolution={resolution}: expected >= 8 px")
        self.factor = self.resolution / self.crop_side
        self._epoch = _SharedEpoch()
        self._store = _PngStore(cache_mb)
        self._decoded = _LRU(decoded_cache_mb)  # off by default: every sample decodes its PNG
        self.stats: dict[str, int] = {}

    def set_epoch(self, epoch: int) -> None:
        self._epoch.set(epoch)

    def episode_key(self, eid: str) -> tuple[str, str]:
        return self.index.episode_key(eid)

    def _rng(self, i: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, self._epoch.get(), i])

    def _rgb(self, eid: str, k: int) -> np.ndarray:
        single_threaded_opencv()  # a spawned worker unpickles the dataset without running __init__
        img = self._decoded.get((eid, k))
        if img is None:
            file = self.index.files[eid]
            try:
                img = decode_png(self._store.png(file, self.index.rows[eid], k))
            except LogError:
                raise S.DatasetError(f"{file}: observation {k} of episode {eid}: its RGB PNG does not decode") from None
            self._decoded.put((eid, k), img)
        return img

    def _crop_origin(self, eid: str, rgb: np.ndarray) -> tuple[int, int]:
        w, h = self.index.image_size(eid)
        return A.center_crop_origin(w, h, self.crop_side)

    def matrix(self, origin: tuple[int, int], aug: np.ndarray | None) -> np.ndarray:
        return view_matrix(origin, self.crop_side, self.resolution, aug)

    def warp(self, rgb: np.ndarray, m: np.ndarray) -> torch.Tensor:
        return to_chw(A.warp_image(rgb, m, (self.resolution, self.resolution)))


# --- heatmap datasets (LP0AP1, KP, LP0LP1) ----------------------------------------------------


class _HeatmapDataset(_Base):
    kind = "pick"
    channels = 1

    def __init__(
        self,
        root,
        augment: bool = False,
        seed: int = 0,
        resolution: int | None = None,
        sigma: float = HEATMAP_SIGMA_PX,
        labels: pa.Table | list[dict] | None = None,
        sources=None,
        max_round: int | None = None,
        augmentation: A.Augmentation | None = None,
        cache_mb: float = 512.0,
        decoded_cache_mb: float = 0.0,
    ):
        super().__init__(root, augment, seed, resolution, augmentation, cache_mb, decoded_cache_mb)
        self.sigma = float(sigma) * self.factor
        table = read_labels(self.root, self.kind, labels, sources, max_round)
        groups: dict[tuple[str, int], list[tuple[int, float, float]]] = collections.defaultdict(list)
        for r in table.to_pylist():
            eid, k = r["episode_id"], int(r["obs_index"])
            if eid not in self.index.files or not 0 <= k < self.index.observations(eid):
                raise S.DatasetError(
                    f"{self.root}: a kind='{self.kind}' label names observation {k} of episode {eid!r}, "
                    "which the dataset does not hold"
                )
            group = groups[(eid, k)]  # an observation with only hidden keypoints is a sample too (empty heatmaps)
            group.extend(self._label_points(r))
        self.samples = []  # (episode_id, obs_index, channels (N,), points (N, 2))
        in_order = sorted(groups.items(), key=lambda item: (self.index.episode_key(item[0][0]), item[0][1]))
        for (eid, k), pts in in_order:
            pts = self._cap(pts)
            ch = np.array([p[0] for p in pts], np.int64)
            xy = np.array([(p[1], p[2]) for p in pts], np.float64).reshape(-1, 2)
            self.samples.append((eid, k, ch, xy))
        self.stats.update(observations=len(self.samples), points=int(sum(len(s[3]) for s in self.samples)))
        if self.stats["points"] == 0:
            raise S.DatasetError(
                f"{self.root}: kind='{self.kind}' labels are there but none is visible; this model needs visible ones"
            )

    def _label_points(self, r: dict):
        yield 0, float(r["u"]), float(r["v"])

    def _cap(self, pts):
        return pts

    def __len__(self) -> int:
        return len(self.samples)

    def _sample(self, i: int):
        """(sample, augmentation rng or None) for item i."""
        return self.samples[self._sample_index(i)], (self._rng(i) if self.augment else None)

    def _sample_index(self, i: int) -> int:
        if not 0 <= i < len(self):
            raise IndexError(f"item {i} of {len(self)}")
        return i

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        (eid, k, ch, xy), rng = self._sample(i)
        rgb = self._rgb(eid, k)
        aug = None if rng is None else self.augmentation.sample(rng, (self.crop_side, self.crop_side))
        m = self.matrix(self._crop_origin(eid, rgb), aug)
        q, inside = A.transform_points(m, xy, (self.resolution, self.resolution))
        heat = np.stack(
            [gaussian_heatmap(q[inside & (ch == c)], self.resolution, self.sigma) for c in range(self.channels)]
        )
        return {"image": self.warp(rgb, m), "heatmap": torch.from_numpy(heat)}

    def key(self, i: int) -> tuple[str, int]:
        """(episode_id, obs_index) of item i."""
        eid, k, _, _ = self.samples[self._sample_index(i)]
        return eid, k


class PickHeatmapDataset(_HeatmapDataset):
    """LP0AP1: o_t's 320x320 centre crop -> one heatmap with a Gaussian at every pick label of o_t."""

    kind, channels = "pick", 1


class KeypointHeatmapDataset(_HeatmapDataset):
    """KP: o_t's 320x320 centre crop -> collar / sleeve / base-corner heatmaps from its visible keypoints.

    Every observation with a keypoint label is a sample (one whose keypoints are all hidden has empty
    heatmaps). Per class at most 1, 2, 2 points are drawn (the first in label order); `stats`
    counts the ones over.
    """

    kind, channels = "keypoint", 3

    def _label_points(self, r: dict):
        if not r["visible"]:
            return
        c = r["keypoint_class"]
        if c is None:
            c = KEYPOINT_CLASSES.get(r["keypoint_name"])
        if c is None or not 0 <= int(c) < 3:
            raise S.DatasetError(
                f"{self.root}: keypoint label of ({r['episode_id']}, obs {r['obs_index']}) "
                f"has no class (keypoint_class={r['keypoint_class']}, name={r['keypoint_name']!r})"
            )
        yield int(c), float(r["u"]), float(r["v"])

    def _cap(self, pts):
        kept, count = [], [0, 0, 0]
        for p in pts:
            if count[p[0]] < KEYPOINT_CAPS[p[0]]:
                kept.append(p)
                count[p[0]] += 1
            else:
                self.stats["points_over_cap"] = self.stats.get("points_over_cap", 0) + 1
        return kept


class FoldHeatmapDataset(_HeatmapDataset):
    """LP0LP1: o_t's 320x320 crop at its centre of mass -> fold pick and fold place heatmaps.

    With `augment`, every labelled observation gives `copies` (20) samples, each under its own LP0LP1
    transform drawn from (seed, item): a fixed x20 dataset, as the paper's 2 demonstrations x 4
    actions x 20 = 160 points (`set_epoch` does not change them).
    """

    kind, channels = "fold", 2
    default_augmentation = A.LP0LP1

    def __init__(self, *args, copies: int = A.LP0LP1_COPIES, crop: str = "com", **kwargs):
        if crop not in ("com", "center"):
            raise ValueError(f"crop={crop!r}: expected 'com' or 'center'")
        self.copies, self.crop = int(copies), crop
        super().__init__(*args, **kwargs)
        if (
            crop == "com"
        ):  # every episode's perception now: a refused logged cell stops the run here, not in a loader worker
            for eid, *_ in self.samples[:1]:
                self.index.perception(eid)

    def _label_points(self, r: dict):
        if r["u2"] is None or r["v2"] is None:
            raise S.DatasetError(
                f"{self.root}: fold label of ({r['episode_id']}, obs {r['obs_index']}) has no place point (u2, v2)"
            )
        yield 0, float(r["u"]), float(r["v"])
        yield 1, float(r["u2"]), float(r["v2"])

    def __len__(self) -> int:
        return len(self.samples) * (self.copies if self.augment else 1)

    def _sample(self, i: int):
        j = self._sample_index(i)
        return self.samples[j], (np.random.default_rng([self.seed, i]) if self.augment else None)

    def _sample_index(self, i: int) -> int:
        super()._sample_index(i)
        return i // self.copies if self.augment else i

    def _crop_origin(self, eid: str, rgb: np.ndarray) -> tuple[int, int]:
        if self.crop == "center":
            return A.center_crop_origin(rgb.shape[1], rgb.shape[0], self.crop_side)
        return com_crop_origin(self.index.perception(eid).mask(rgb), self.crop_side)


# --- transition datasets (IDYN, CRL) ----------------------------------------------------------


class _TransitionDataset(_Base):
    crop_side = DYNAMICS_CROP
    default_augmentation = A.DYNAMICS
    default_outside = "skip"

    def __init__(
        self,
        root,
        augment: bool = False,
        seed: int = 0,
        resolution: int | None = None,
        outside: str | None = None,
        augmentation: A.Augmentation | None = None,
        cache_mb: float = 512.0,
        decoded_cache_mb: float = 0.0,
        coverage_scale_px: float | None = None,
    ):
        self.coverage_scale_px = coverage_scale_px
        super().__init__(root, augment, seed, resolution, augmentation, cache_mb, decoded_cache_mb)
        self.outside = outside or self.default_outside
        if self.outside not in ("skip", "clip"):
            raise ValueError(f"outside={outside!r}: expected 'skip' or 'clip'")
        self.samples = []  # (episode_id, step, points (2, 2), delta coverage)
        rows = no_action = out_of_crop = clipped = 0
        for eid in sorted(self.index.files, key=self.index.episode_key):
            m = self.index.meta[eid]
            origin = A.center_crop_origin(*self.index.image_size(eid), self.crop_side)
            for j in range(self.index.rows[eid]):
                rows += 1
                p = [m["pick_u"][j], m["pick_v"][j], m["place_u"][j], m["place_v"][j]]
                if any(x is None or not math.isfinite(x) for x in p):
                    no_action += 1
                    continue
                xy = np.array(p, np.float64).reshape(2, 2)
                _, inside = A.transform_points(A.crop(*origin), xy, (self.crop_side, self.crop_side))
                if not inside.all():
                    if self.outside == "skip":
                        out_of_crop += 1
                        continue
                    clipped += 1
                if self.coverage_scale_px:
                    delta = (m["coverage_after_px"][j] - m["coverage_before_px"][j]) / self.coverage_scale_px
                else:
                    delta = m["coverage_after"][j] - m["coverage_before"][j]
                self.samples.append((eid, int(m["step"][j]), xy, float(np.clip(delta, -1.0, 1.0))))
        self.stats.update(
            rows=rows,
            used=len(self.samples),
            skipped_no_action=no_action,
            skipped_outside_crop=out_of_crop,
            clipped_to_crop=clipped,
        )
        if not self.samples:
            raise S.DatasetError(
                f"{self.root}: no transition with a pick and a place point inside the "
                f"{self.crop_side}x{self.crop_side} centre crop ({self.stats})"
            )

    def __len__(self) -> int:
        return len(self.samples)

    def key(self, i: int) -> tuple[str, int]:
        """(episode_id, step) of item i."""
        return self.samples[i][0], self.samples[i][1]

    def _geometry(self, i: int, eid: str, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The sample's matrix and its action normalised to [0, 1] of the output (u / side, pixel edges)."""
        origin = A.center_crop_origin(*self.index.image_size(eid), self.crop_side)
        side = (self.resolution, self.resolution)
        m = self.matrix(origin, None)
        if self.augment:
            rng = self._rng(i)
            for _ in range(MAX_AUGMENT_TRIES):
                cand = self.matrix(origin, self.augmentation.sample(rng, (self.crop_side, self.crop_side)))
                if self.outside == "clip" or A.transform_points(cand, xy, side)[1].all():
                    m = cand
                    break
        q, _ = A.transform_points(m, xy, side)
        return m, points_to_unit(q, self.resolution).reshape(4).astype(np.float32)


class InverseDynamicsDataset(_TransitionDataset):
    """IDYN: (o_t, o_t+1), 360x360 centre crops -> the action (p0u, p0v, p1u, p1v) in [0, 1] of the crop.

    Normalisation: a point at crop pixel (x, y) (pixel centres at integers) is ((x + 0.5) / 360,
    (y + 0.5) / 360), so 0 and 1 are the crop's edges, at any `resolution`. Transitions whose pick
    or place lies outside the crop are skipped (`stats['skipped_outside_crop']`; `outside='clip'`
    keeps them clipped to the crop, as the paper's code does). Both images get the same augmentation.
    """

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        eid, t, xy, _ = self.samples[i]
        m, action = self._geometry(i, eid, xy)
        return {
            "obs": self.warp(self._rgb(eid, t), m),
            "next": self.warp(self._rgb(eid, t + 1), m),
            "action": torch.from_numpy(action),
        }


class CoverageDynamicsDataset(_TransitionDataset):
    """CRL: (o_t, action) -> delta = coverage_after - coverage_before, clipped to [-1, 1].

    Input and action as IDYN. The coverages are the logged ones: the garment mask of the whole
    observation as a fraction of the flat shirt's (47,000 px), so delta is the change in flat-shirt
    units; `coverage_scale_px=50_000` gives the public code's (after_px - before_px) / 50,000 instead.
    The target is that of the un-augmented transition; the mild DYNAMICS augmentation changes
    areas by at most 4 %, which it ignores. Transitions with a point outside the crop are
    kept with the point clipped to the crop (`outside='clip'`, the paper's code; `stats['clipped_to_crop']`),
    since the coverage change they record is real; `outside='skip'` drops them as IDYN does.
    """

    default_outside = "clip"

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        eid, t, xy, delta = self.samples[i]
        m, action = self._geometry(i, eid, xy)
        return {
            "obs": self.warp(self._rgb(eid, t), m),
            "action": torch.from_numpy(action),
            "delta": torch.tensor([delta], dtype=torch.float32),
        }
