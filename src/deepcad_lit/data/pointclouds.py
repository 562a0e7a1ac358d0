"""Point clouds of CAD models: the cached training clouds, their noise and augmentation, and
the readers of scans and meshes that ``task=pc2cad`` takes.

The cache
---------
One h5 file beside the vectors, ``<root>/points_<source>_<n>.h5`` (:func:`cache_path`):

- ``ids`` (M,) str, ``points`` (M, n, 6) float32: points then unit outward normals, in the
  DeepCAD normalised frame (no centring: the frame of the vectors the autoencoder encodes);
- ``failed_ids`` / ``failed_reasons`` (F,) str: models whose solid could not be built or
  sampled (the kernel's verdict; timeouts and worker crashes are not recorded, so a rerun
  tries them again, unless the caller says otherwise: a procedural pool records them too);
- attributes ``n_points``, ``source``, ``seed``, ``format``, ``code_version`` (informative:
  a cache is not resampled when the code changes; delete the file to do so).

``source``: ``json`` samples the unquantised JSON shape (normalised by
``seq.normalization_scale()``, as the evaluation's ground truth is), ``vec`` the shape of the
quantised vector. Clouds come from the fault-isolated workers of
:mod:`deepcad_lit.cad.workers` (one model may hang or crash its process, not the run).

Computed once, resumable, atomic: :func:`build_point_cache` samples only the ids the file
lacks, appending each finished chunk to a partial file ``.partial-<name>`` (datasets resized
and flushed, a ``complete`` attribute false) that becomes the cache by one ``os.replace``
when every requested id is in. A killed run leaves at most the partial file, which the next
run resumes (or, if it cannot be read, discards); the cache itself is only ever a complete
file. :class:`PointCloudStore` reads it, lazily, once per process (DataLoader workers
included).

Noise and augmentation (:func:`perturb_cloud`, :class:`CloudPerturbation`): noise uniform in
[-a, a] along each point's normal (the supplement's noisy setting, a = 0.02), or with an
amplitude of its own per cloud; Gaussian jitter; random rotation about a random axis by up to
``rotate`` degrees, isotropic or per-axis scaling (all off by default); a fresh subset of a
denser cached cloud (``subsample``: e.g. 2,048 of 8,192, so no two epochs see the same points).

Scan-like corruptions (:mod:`deepcad_lit.data.corrupt`, the ``corruption`` of a
:class:`CloudPerturbation`; all off by default): uneven density, a missing side, a hole, a
small misalignment, each with a probability and a magnitude, the count kept by refilling from
what is left; where each sits against the frame, and why, is that module's doc.

The frame the encoder reads (``points.frame``, :mod:`deepcad_lit.cad.frame`): the cache stays
in the dataset frame whatever the option, and the :class:`CloudPerturbation` puts each cloud
in its frame last, after its subset and noise are drawn (``bbox``, the default: its own
bounding box centred, largest half-extent 0.75, as ``task=pc2cad`` frames a scan; ``dataset``:
as cached). One cache serves both frames, so the two never mix in it.

Readers (:func:`read_point_cloud`): ``.ply`` (points or a mesh), ``.xyz`` (text, 3 or 6
columns), ``.npy`` ((N, 3) or (N, 6)), ``.stl`` / ``.obj`` meshes (sampled by area). Bad input
raises :class:`PointCloudInputError` (a CADFormatError) naming the file and the reason; a
number of the file that is NaN or infinite -- a coordinate, a normal, any property of a PLY
element, an STL facet's normal, an OBJ record -- is one, naming the point / vertex / facet and
the field (the mesh readers would otherwise drop or recompute some of them silently).
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from deepcad_lit.cad.errors import CADFormatError
from deepcad_lit.cad.frame import DATASET, check_frame, frame_cloud
from deepcad_lit.progress import progress_bar

from .corrupt import ScanCorruption, child_generator, random_rotation, refill

log = logging.getLogger(__name__)

N_POINTS = 2048
SOURCES = ("json", "vec")
CACHE_FORMAT = 1
PARTIAL_PREFIX = ".partial-"
MIN_POINTS = 16                 # fewer than this is not a cloud the encoder can read
_STR = h5py.string_dtype("utf-8")


class PointCloudInputError(CADFormatError):
    """A point-cloud or mesh file that cannot be used, with the file and the reason (a
    CADFormatError, so a ValueError)."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path = str(path)
        super().__init__(reason, str(path))


def cache_path(root: str | os.PathLike, source: str = "json", n_points: int = N_POINTS
               ) -> Path:
    """``root/points_<source>_<n_points>.h5``."""
    return Path(root) / f"points_{source}_{int(n_points)}.h5"


def _partial_path(path: Path) -> Path:
    return path.with_name(PARTIAL_PREFIX + path.name)


# --- reading the cache ---------------------------------------------------------------------

def _strings(ds) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in ds[()]]


def read_cache_index(path: str | os.PathLike) -> tuple[list[str], dict[str, str], dict]:
    """(ids with clouds, {failed id: reason}, attributes) of a cache or partial file.

    Raises OSError / KeyError where the file cannot be read as one."""
    with h5py.File(path, "r") as f:
        n = int(f.attrs["n_done"])
        ids = _strings(f["ids"])[:n]
        n_failed = int(f.attrs["n_failed"])
        failed = dict(zip(_strings(f["failed_ids"])[:n_failed],
                          _strings(f["failed_reasons"])[:n_failed]))
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    if len(ids) != n:
        raise KeyError(f"{n} clouds recorded, {len(ids)} ids")
    return ids, failed, attrs


class PointCloudStore:
    """The clouds of a cache file by id: ``store.get(id) -> (n, 6) float32`` (KeyError for
    an id it lacks), ``id in store``, :attr:`failed` ({id: reason}).

    The h5 file is opened on first use in each process (h5py handles do not survive a fork).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"point cloud cache {self.path} does not exist")
        try:
            ids, self.failed, self.attrs = read_cache_index(self.path)
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"{self.path}: not a point cloud cache ({type(e).__name__}: {e})"
                             ) from e
        if not self.attrs.get("complete", False):
            raise ValueError(f"{self.path}: an incomplete point cloud cache")
        self.index = {mid: i for i, mid in enumerate(ids)}
        self.n_points = int(self.attrs["n_points"])
        self._file: h5py.File | None = None
        self._pid: int | None = None

    def __contains__(self, mid: str) -> bool:
        return mid in self.index

    def __len__(self) -> int:
        return len(self.index)

    def get(self, mid: str) -> np.ndarray:
        row = self.index[mid]
        if self._file is None or self._pid != os.getpid():
            self._file, self._pid = h5py.File(self.path, "r"), os.getpid()
        return np.asarray(self._file["points"][row], dtype=np.float32)

    def __getstate__(self):             # DataLoader workers pickle the dataset
        state = dict(self.__dict__)
        state["_file"], state["_pid"] = None, None
        return state


# --- building the cache --------------------------------------------------------------------

def _new_file(path: Path, n_points: int, source: str, seed: int) -> None:
    from deepcad_lit.cad.workers import code_version
    with h5py.File(path, "w") as f:
        f.create_dataset("ids", shape=(0,), maxshape=(None,), dtype=_STR, chunks=(1024,))
        f.create_dataset("points", shape=(0, n_points, 6), maxshape=(None, n_points, 6),
                         dtype=np.float32, chunks=(1, n_points, 6))
        f.create_dataset("failed_ids", shape=(0,), maxshape=(None,), dtype=_STR, chunks=(256,))
        f.create_dataset("failed_reasons", shape=(0,), maxshape=(None,), dtype=_STR,
                         chunks=(256,))
        f.attrs.update({"n_points": n_points, "source": source, "seed": seed,
                        "format": CACHE_FORMAT, "code_version": code_version(),
                        "n_done": 0, "n_failed": 0, "complete": False})


def _check_attrs(path: Path, attrs: Mapping, n_points: int, source: str, seed: int) -> None:
    want = {"n_points": n_points, "source": source, "seed": seed, "format": CACHE_FORMAT}
    got = {k: attrs.get(k) for k in want}
    if any(got[k] != v for k, v in want.items()):
        raise ValueError(f"{path} holds clouds of {got}, not {want}: delete it or choose "
                         "another cache")


def _append(path: Path, clouds: Sequence[tuple[str, np.ndarray]],
            failures: Sequence[tuple[str, str]]) -> None:
    """Append clouds and failures to a partial file; the counts last, then flush."""
    with h5py.File(path, "a") as f:
        n, n_failed = int(f.attrs["n_done"]), int(f.attrs["n_failed"])
        if clouds:
            for name in ("ids", "points"):       # rows past n_done: a killed run's, dropped
                f[name].resize(n + len(clouds), axis=0)
            f["points"][n:n + len(clouds)] = np.stack([c for _, c in clouds]).astype(np.float32)
            f["ids"][n:n + len(clouds)] = [mid for mid, _ in clouds]
        if failures:
            for name in ("failed_ids", "failed_reasons"):
                f[name].resize(n_failed + len(failures), axis=0)
            f["failed_ids"][n_failed:] = [mid for mid, _ in failures]
            f["failed_reasons"][n_failed:] = [r for _, r in failures]
        f.flush()
        f.attrs["n_done"] = n + len(clouds)
        f.attrs["n_failed"] = n_failed + len(failures)
        f.flush()


def _trim(path: Path) -> None:
    """Cut a partial file's datasets to its recorded counts (a killed run may have resized
    them past), then mark it complete."""
    with h5py.File(path, "a") as f:
        n, n_failed = int(f.attrs["n_done"]), int(f.attrs["n_failed"])
        for name in ("ids", "points"):
            f[name].resize(n, axis=0)
        for name in ("failed_ids", "failed_reasons"):
            f[name].resize(n_failed, axis=0)
        f.attrs["complete"] = True
        f.flush()


@dataclass
class CacheReport:
    path: str
    requested: int
    sampled: int            # clouds made by this call
    failed: int             # of the requested ids, models with no cloud (kernel verdicts)
    retried_later: int      # timeouts / crashes of this call: not recorded, tried next time
    seconds: float


def build_point_cache(path: str | os.PathLike, items: Mapping[str, object],
                      n_points: int = N_POINTS, source: str = "json", seed: int = 0,
                      workers: int | None = None, timeout: float | None = 60.0,
                      chunk: int = 64, progress: bool = False,
                      job: Callable | None = None, retry_unfinished: bool = True
                      ) -> CacheReport:
    """Make sure the cache ``path`` holds a cloud (or a recorded failure) for every id of
    ``items`` ({id: a JSON path or an (N, 17) vector}, what the workers build); sample only
    what is missing (module doc). ``chunk``: models per append. ``retry_unfinished``: leave
    a timeout or a worker crash unrecorded, so that the next call tries the model again
    (the default: every model of a data set counts); False records it as a failure (a pool
    of procedural models, where one model is one of thousands and a rerun should sample
    nothing). Returns counts and time."""
    from deepcad_lit.cad.points import build_and_sample_normals, split_points_normals
    from deepcad_lit.cad.workers import _cacheable, sample_clouds

    path = Path(path)
    job = build_and_sample_normals if job is None else job
    t0 = time.perf_counter()
    have: set[str] = set()
    if path.is_file():
        ids, failed, attrs = read_cache_index(path)
        _check_attrs(path, attrs, n_points, source, seed)
        have = set(ids) | set(failed)
    todo = [mid for mid in items if mid not in have]
    if not todo:
        return CacheReport(str(path), len(items), 0, _n_failed(path, items), 0,
                           time.perf_counter() - t0)
    partial = _partial_path(path)
    if partial.exists():
        try:
            ids, failed, attrs = read_cache_index(partial)
            _check_attrs(partial, attrs, n_points, source, seed)
            if not have <= set(ids) | set(failed):   # not started from this cache
                raise ValueError("older than the cache")
            have = set(ids) | set(failed)
            log.info("resuming %s: %d models already sampled", partial, len(have))
        except (OSError, KeyError, ValueError) as e:
            log.warning("discarding %s (%s)", partial, e)
            partial.unlink()
    if not partial.exists():
        partial.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file():
            shutil.copyfile(path, partial)
            with h5py.File(partial, "a") as f:
                f.attrs["complete"] = False
        else:
            _new_file(partial, n_points, source, seed)
    todo = [mid for mid in items if mid not in have]
    log.info("sampling %d clouds of %d points (%s) into %s", len(todo), n_points, source, path)
    sampled = later = 0
    with progress_bar("point clouds", len(todo), enabled=progress) as update:
        for lo in range(0, len(todo), chunk):
            part = todo[lo:lo + chunk]
            results = sample_clouds({mid: items[mid] for mid in part}, n_points=n_points,
                                    seed=seed, workers=workers, timeout=timeout,
                                    cache_dir=None, job=job)
            clouds, failures = [], []
            for mid, r in results.items():
                if r.valid:
                    clouds.append((mid, split_points_normals(r.points)))
                elif _cacheable(r) or not retry_unfinished:
                    failures.append((mid, r.reason or "unknown"))
                else:
                    later += 1
                    log.warning("%s: %s (not recorded: tried again next time)", mid, r.reason)
            _append(partial, clouds, failures)
            sampled += len(clouds)
            update(advance=len(part))
    _trim(partial)
    os.replace(partial, path)
    report = CacheReport(str(path), len(items), sampled, _n_failed(path, items), later,
                         time.perf_counter() - t0)
    log.info("%s: %d clouds sampled, %d of %d requested models without a cloud, %.1fs",
             path, sampled, report.failed, len(items), report.seconds)
    return report


def _n_failed(path: Path, items: Iterable[str]) -> int:
    ids, failed, _ = read_cache_index(path)
    have = set(ids)
    return sum(mid not in have for mid in items)


# --- noise and augmentation ----------------------------------------------------------------

def perturb_cloud(cloud: np.ndarray, rng: np.random.Generator, noise: float = 0.0,
                  rotate: float = 0.0, scale: float = 0.0, jitter: float = 0.0,
                  anisotropic: float = 0.0, noise_up_to: float = 0.0) -> np.ndarray:
    """(n, 6) points + normals -> the same, perturbed (module doc); float32.

    ``noise``: each point moved along its normal by a uniform draw in [-noise, noise];
    ``noise_up_to``: the same with the cloud's own amplitude, drawn uniform in [0, a] (so a
    training set spans clean and noisy clouds); ``jitter``: Gaussian noise of this standard
    deviation on every coordinate; ``rotate``: max degrees about a random axis (points and
    normals); ``scale``: a factor uniform in [1 - scale, 1 + scale] (points only);
    ``anisotropic``: one such factor per axis (points; the normals follow, renormalised).
    Zero: that step is skipped, and its draw is not made (a perturbation of fewer steps
    draws the same numbers for the steps it has).
    """
    cloud = np.array(cloud, dtype=np.float64)
    pts, nrm = cloud[:, :3], cloud[:, 3:6]
    if noise:
        pts += nrm * rng.uniform(-noise, noise, size=(len(pts), 1))
    if rotate:
        rot = random_rotation(rng, rotate)
        pts, nrm = pts @ rot.T, nrm @ rot.T
    if scale:
        pts = pts * rng.uniform(1 - scale, 1 + scale)
    if noise_up_to:
        amplitude = rng.uniform(0.0, noise_up_to)
        pts += nrm * rng.uniform(-amplitude, amplitude, size=(len(pts), 1))
    if jitter:
        pts += rng.normal(0.0, jitter, size=pts.shape)
    if anisotropic:
        factors = rng.uniform(1 - anisotropic, 1 + anisotropic, size=3)
        pts = pts * factors
        nrm = nrm / factors                  # normals transform by the inverse transpose
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm = np.where(length > 0, nrm / np.where(length > 0, length, 1), 0.0)
    return np.concatenate([pts, nrm], axis=1).astype(np.float32)


def subsample_cloud(cloud: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` rows of ``cloud`` drawn without replacement (in their stored order); the cloud
    itself where it has no more than ``n``."""
    if len(cloud) <= n:
        return cloud
    return cloud[np.sort(rng.choice(len(cloud), size=int(n), replace=False))]


@dataclass(frozen=True)
class CloudPerturbation:
    """What a dataset does to each cached cloud (the ``points`` options of the DataModule):
    draw ``subsample`` of its points (None: all), then :func:`perturb_cloud` with the rest,
    then put it in ``frame`` (:func:`deepcad_lit.cad.frame.frame_cloud`: ``bbox`` fits the box
    frame to the cloud as drawn, as ``task=pc2cad`` fits it to a scan as read; ``dataset``
    leaves it in the cache's frame). The DataModule gives the training split every option and
    the others ``noise``, ``subsample`` and ``frame`` only (a fixed draw per model there:
    :class:`CADVectorDataset`). In the box frame a ``scale`` draw is undone by the framing
    (the frame fixes the size), an ``anisotropic`` one only in part.

    ``corruption`` (:class:`deepcad_lit.data.corrupt.ScanCorruption`; None or all off: none):
    the scan-like corruptions, at their places around these steps (that module's doc): the
    removals on the whole cached cloud, then a refill to the count the subset would have in
    place of the subset; the misalignment's rotation after ``perturb_cloud``, before the
    frame; its shift and scale after the frame. Their draws come from a child generator, so
    the clean steps draw the same numbers with or without them."""

    noise: float = 0.0
    rotate: float = 0.0
    scale: float = 0.0
    jitter: float = 0.0
    anisotropic: float = 0.0
    noise_up_to: float = 0.0
    subsample: int | None = None
    frame: str = DATASET
    corruption: ScanCorruption | None = None

    def __post_init__(self):
        check_frame(self.frame, "points.frame")

    @property
    def _perturbs(self) -> bool:
        return any((self.noise, self.rotate, self.scale, self.jitter, self.anisotropic,
                    self.noise_up_to))

    @property
    def _corrupts(self) -> bool:
        return self.corruption is not None and self.corruption.active

    @property
    def active(self) -> bool:
        """Whether it draws anything (then the sampler gives item seeds: new draws each
        epoch)."""
        return bool(self.subsample) or self._perturbs or self._corrupts

    @property
    def identity(self) -> bool:
        """Whether it leaves every cloud as it is."""
        return not self.active and self.frame == DATASET

    def __call__(self, cloud: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        corruption = self.corruption if self._corrupts else None
        scan_rng = child_generator(rng) if corruption is not None else None
        keep = corruption.keep(cloud, scan_rng) if corruption is not None else None
        if keep is not None:                 # a removal fired: the subset's count, refilled
            n = min(int(self.subsample), len(cloud)) if self.subsample else len(cloud)
            cloud = refill(cloud, keep, n, rng)
        elif self.subsample:
            cloud = subsample_cloud(cloud, int(self.subsample), rng)
        if self._perturbs:
            cloud = perturb_cloud(cloud, rng, self.noise, self.rotate, self.scale, self.jitter,
                                  self.anisotropic, self.noise_up_to)
        misaligned = False
        if corruption is not None:
            cloud, misaligned = corruption.turn(cloud, scan_rng)
        cloud = frame_cloud(np.asarray(cloud, np.float32), self.frame)
        if misaligned:
            cloud = corruption.jitter(cloud, scan_rng).astype(np.float32)
        return cloud


# --- files of scans and meshes ---------------------------------------------------------------

POINT_FORMATS = (".ply", ".xyz", ".npy")
MESH_FORMATS = (".stl", ".obj")
FORMATS = POINT_FORMATS + MESH_FORMATS


def _spelled(value: float) -> str:
    return "NaN" if np.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


def _check_finite(values: np.ndarray, path, what: str, columns: Sequence[str],
                  rows: Sequence[str] | None = None) -> None:
    """A PointCloudInputError naming the first non-finite value of ``values`` (N, C): ``what``
    and its index (or ``rows[i]``), the column's name; how many more there are."""
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        i, c = (int(k) for k in bad[0])
        where = rows[i] if rows is not None else f"{what} {i}"
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise PointCloudInputError(path, f"non-finite number {_spelled(values[i, c])} in "
                                         f"{where}, {columns[c]}{more}")


XYZ = ("x", "y", "z")
NORMAL_NAMES = ("nx", "ny", "nz")
_NON_FINITE_TOKEN = re.compile(r"[-+]?(nan|inf|infinity)", re.IGNORECASE)
_OBJ_RECORDS = {"v": ("vertex", ("x", "y", "z", "w", "r", "g", "b")),
                "vn": ("vertex normal", XYZ), "vt": ("texture coordinate", ("u", "v", "w")),
                "vp": ("parameter-space vertex", ("u", "v", "w"))}
_STL_DTYPE = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])


def _token_non_finite(token: str) -> bool:
    if _NON_FINITE_TOKEN.fullmatch(token):
        return True
    try:
        return not np.isfinite(float(token))     # e.g. 1e999: infinite as a float
    except ValueError:
        return False


def _check_obj_numbers(path: Path) -> None:
    """Every number of an OBJ's v / vn / vt / vp records (trimesh drops some of them)."""
    counts: dict[str, int] = {}
    with open(path, encoding="utf-8", errors="replace") as f:
        for line_no, line in enumerate(f, 1):
            tokens = line.split()
            if not tokens or tokens[0] not in _OBJ_RECORDS:
                continue
            kind, names = _OBJ_RECORDS[tokens[0]]
            index = counts.get(tokens[0], 0)
            counts[tokens[0]] = index + 1
            for k, tok in enumerate(tokens[1:]):
                if _token_non_finite(tok):
                    field = names[k] if k < len(names) else f"value {k + 1}"
                    raise PointCloudInputError(path, f"non-finite number {tok} in {kind} "
                                                     f"{index} (line {line_no}), {field}")


def _check_stl_numbers(path: Path) -> None:
    """Every number of an STL file, binary or ASCII: each facet's normal (which trimesh
    recomputes where it is not finite) and its three vertices."""
    data = path.read_bytes()
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n >= 0 and len(data) == 84 + 50 * n:                     # binary
        facets = np.frombuffer(data, _STL_DTYPE, count=n, offset=84)
        _check_finite(facets["normal"], path, "facet", [f"normal {c}" for c in XYZ])
        corners = [f"vertex {k} {c}" for k in range(3) for c in XYZ]
        _check_finite(facets["vertices"].reshape(n, 9), path, "facet", corners)
        return
    facet = -1
    for line_no, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        tokens = line.split()
        if tokens[:2] == ["facet", "normal"]:
            facet, corner, values, names = facet + 1, -1, tokens[2:], [f"normal {c}" for c in XYZ]
        elif tokens[:1] == ["vertex"]:
            corner += 1
            values, names = tokens[1:], [f"vertex {corner} {c}" for c in XYZ]
        else:
            continue
        for k, tok in enumerate(values):
            if _token_non_finite(tok):
                field = names[k] if k < len(names) else f"value {k + 1}"
                raise PointCloudInputError(path, f"non-finite number {tok} in facet "
                                                 f"{max(facet, 0)} (line {line_no}), {field}")


def _ply_columns(data) -> dict[str, np.ndarray]:
    """The properties of one parsed PLY element by name: trimesh gives a structured array
    for a binary file, a dict of (n, 1) arrays for an ASCII one."""
    if isinstance(data, dict):
        return {str(k): np.asarray(v) for k, v in data.items()}
    names = getattr(getattr(data, "dtype", None), "names", None) or ()
    return {name: np.asarray(data[name]) for name in names}


def _check_ply_numbers(loaded, path: Path) -> None:
    """Every numeric property of every element of a PLY file (as trimesh parsed it)."""
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {}) or {}
    for element, content in raw.items():
        data = content.get("data") if isinstance(content, dict) else None
        for name, column in _ply_columns(data).items():
            if column.dtype.kind != "f" or not len(column):
                continue                 # integers (and index lists) are always finite
            column = column.reshape(len(column), -1)
            _check_finite(column, path, element, [name] * column.shape[1])


def _sample_mesh(mesh, n_points: int, seed: int, path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if len(mesh.faces) == 0:
        raise PointCloudInputError(path, "a mesh with no faces")
    _check_finite(np.asarray(mesh.vertices, np.float64), path, "vertex", XYZ)
    if not mesh.area > 0:
        raise PointCloudInputError(path, "the mesh has zero surface area")
    pts, faces = trimesh.sample.sample_surface(mesh, int(n_points), seed=seed)
    tri = mesh.vertices[mesh.faces[faces]]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.asarray(pts, np.float64), nrm


def _load_trimesh(path: Path):
    import trimesh
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as e:                     # trimesh raises many kinds
        raise PointCloudInputError(path, f"cannot be read ({type(e).__name__}: {e})") from e
    if isinstance(loaded, trimesh.Scene):
        geoms = list(loaded.geometry.values())
        meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh)]
        if meshes:
            return trimesh.util.concatenate(meshes)
        clouds = [g for g in geoms if isinstance(g, trimesh.PointCloud)]
        if clouds:
            return trimesh.PointCloud(np.concatenate([c.vertices for c in clouds]))
        raise PointCloudInputError(path, "a mesh with no faces" if path.suffix.lower()
                                   in MESH_FORMATS else "no mesh or points in the file")
    return loaded


def _as_points(array: np.ndarray, path) -> tuple[np.ndarray, np.ndarray | None]:
    array = np.asarray(array)
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise PointCloudInputError(path, f"an array of shape {array.shape}; expected (N, 3) "
                                         "points or (N, 6) points and normals")
    try:
        array = array.astype(np.float64)
    except (TypeError, ValueError) as e:
        raise PointCloudInputError(path, f"not numbers ({e})") from e
    pts = array[:, :3]
    nrm = array[:, 3:6] if array.shape[1] == 6 else None
    return pts, nrm


def read_point_cloud(path: str | os.PathLike, n_points: int = N_POINTS, seed: int = 0,
                     min_points: int = MIN_POINTS) -> tuple[np.ndarray, np.ndarray | None]:
    """A scan or mesh file -> (points (n_points, 3) float64, normals (n_points, 3) or None),
    in the file's own frame and units.

    Meshes (``.stl``, ``.obj``, a ``.ply`` with faces) are sampled uniformly by area (normals
    of their triangles). Point files (``.ply`` vertices, ``.xyz`` text of 3 or 6 columns,
    ``.npy`` (N, 3) or (N, 6)) with more than ``n_points`` points are subsampled without
    replacement, with fewer, topped up by repeating points; both draws use ``seed``. Raises
    :class:`PointCloudInputError` (empty file, unreadable, NaN or inf values, fewer than
    ``min_points`` points, all points at one place, a mesh with no faces, an unknown
    extension), naming the file.
    """
    import trimesh

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise PointCloudInputError(path, f"unknown extension {path.suffix!r}; expected one "
                                         f"of {', '.join(FORMATS)}")
    if not path.is_file():
        raise PointCloudInputError(path, "no such file")
    if path.stat().st_size == 0:
        raise PointCloudInputError(path, "empty file")
    normals: np.ndarray | None
    if ext == ".stl":
        _check_stl_numbers(path)
    elif ext == ".obj":
        _check_obj_numbers(path)
    if ext in MESH_FORMATS or ext == ".ply":
        loaded = _load_trimesh(path)
        if ext == ".ply":
            _check_ply_numbers(loaded, path)
        if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
            pts, normals = _sample_mesh(loaded, n_points, seed, path)
            _check_points(pts, path, min_points)
            return pts, normals
        if ext in MESH_FORMATS:
            raise PointCloudInputError(path, "a mesh with no faces")
        vertex_normals = None
        if isinstance(loaded, trimesh.PointCloud):
            vertex_normals = _ply_normals(loaded)
        pts, normals = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), np.float64), \
            vertex_normals
    elif ext == ".xyz":
        try:
            text = path.read_text(encoding="utf-8", errors="strict")
            numbered = [(k, line.replace(",", " ").split())
                        for k, line in enumerate(text.splitlines(), 1)
                        if line.strip() and not line.lstrip().startswith("#")]
            rows = [r for _, r in numbered]
            labels = [f"point {i} (line {k})" for i, (k, _) in enumerate(numbered)]
            if not rows:
                raise PointCloudInputError(path, "no points in the file")
            widths = {len(r) for r in rows}
            if len(widths) != 1:
                raise PointCloudInputError(path, f"rows of {sorted(widths)} columns")
            array = np.array(rows, dtype=np.float64)
            _check_finite(array, path, "point", XYZ + NORMAL_NAMES, labels)
        except UnicodeDecodeError as e:
            raise PointCloudInputError(path, "not a text file") from e
        except ValueError as e:
            if isinstance(e, PointCloudInputError):
                raise
            raise PointCloudInputError(path, f"not numbers ({e})") from e
        pts, normals = _as_points(array, path)
    else:                                                        # .npy
        try:
            array = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise PointCloudInputError(path, f"not a .npy array ({e})") from e
        pts, normals = _as_points(array, path)
    _check_points(pts, path, min_points)
    if normals is not None:
        _check_finite(normals, path, "point", NORMAL_NAMES)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(length > 0, normals / np.where(length > 0, length, 1), 0.0)
    rng = np.random.default_rng(seed)
    if len(pts) >= n_points:
        pick = np.sort(rng.choice(len(pts), size=n_points, replace=False))
    else:
        pick = np.concatenate([np.arange(len(pts)),
                               rng.choice(len(pts), size=n_points - len(pts), replace=True)])
    return pts[pick], None if normals is None else normals[pick]


def _ply_normals(cloud) -> np.ndarray | None:
    """The vertex normals of a point-cloud PLY (nx, ny, nz properties), if it has them."""
    try:
        vertex = _ply_columns(cloud.metadata.get("_ply_raw", {}).get("vertex", {}).get("data"))
        if all(k in vertex for k in NORMAL_NAMES):
            return np.stack([vertex[k].reshape(-1) for k in NORMAL_NAMES],
                            axis=1).astype(np.float64)
    except (AttributeError, TypeError):
        pass
    return None


def _check_points(pts: np.ndarray, path, min_points: int) -> None:
    if len(pts) == 0:
        raise PointCloudInputError(path, "no points in the file")
    _check_finite(pts, path, "point", XYZ)
    if len(pts) < min_points:
        raise PointCloudInputError(path, f"{len(pts)} points; at least {min_points} needed")
    if not np.ptp(pts, axis=0).max() > 0:
        raise PointCloudInputError(path, "every point is at the same place")


__all__ = ["PointCloudStore", "PointCloudInputError", "build_point_cache", "cache_path",
           "read_cache_index", "perturb_cloud", "subsample_cloud", "CloudPerturbation",
           "random_rotation", "read_point_cloud", "CacheReport", "N_POINTS", "SOURCES", "FORMATS",
           "POINT_FORMATS", "MESH_FORMATS", "MIN_POINTS"]
