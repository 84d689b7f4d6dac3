"""Read and write a dataset folder: ``dataset.json`` plus the images it names (`trimule-dataset/1`).

Reading validates everything before anything is computed or written: the JSON (UTF-8, finite
numbers, bounded nesting), every key, shape and notation (`app.dataset.poses`), and that every
image named exists and is an image OpenCV can read. A refusal is one `DatasetError` naming the
key (``views[3].robot_pose.euler``) or the file. Translations come back in metres.

Writing (`replace_folder`) builds the folder in a temporary sibling and renames it into place, so
a failure leaves nothing half-written; a ``.trimule-manifest.json`` lists every file the tool
wrote, and ``overwrite`` replaces an existing folder only when it holds nothing else.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.dataset.errors import DatasetError
from app.dataset.poses import UNITS, numbers, parse_robot_pose, rigid
from app.dataset.values import MAX_NESTING as MAX_NESTING
from app.dataset.values import load_json_file
from vision.targets import TargetSpec, TargetSpecError

FORMAT = "trimule-dataset/1"
DATASET_FILE = "dataset.json"
MANIFEST_FILE = ".trimule-manifest.json"
_TOP_KEYS = {"format", "units", "camera", "target", "views", "name", "notes", "source"}
_VIEW_KEYS = {"image", "robot_pose", "T_C_T", "name", "datum", "role", "joints"}


@dataclass(frozen=True)
class DatasetCamera:
    """Intrinsics given by the dataset: K (3x3 px), dist (5,) OpenCV k1 k2 p1 p2 k3, image size.

    ``nominal`` (dataset key ``camera.nominal``, default false): the values are a datasheet's, the
    start of a calibration rather than its result, so `trimule calibrate --dataset` refines them
    jointly with X from the images; a camera that is not nominal is taken as known.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    nominal: bool = False


@dataclass(frozen=True)
class DatasetView:
    """One view.

    Attributes:
        name: the image file name, or ``name``, or ``view_<index>``.
        image: path of the image, or None for a pose-only view.
        T_B_E: robot pose (4x4, metres), rotation projected onto SO(3); None when the view has no
            ``robot_pose`` (board photos for an intrinsics-only calibration).
        T_C_T: target pose measured by another system (4x4, metres) or None.
        datum: which datum the view looks at (0 primary, 1 secondary) when the file says so.
        role: free label (``calibration``, ``datum``) when the file says so.
        joints: the controller's actuated joints ``(rho1, rho2, rho3, A, C)`` (5,), m and rad
            (the file's ``joints``: the struts in ``units``, A and C in radians), or None.
    """

    index: int
    name: str
    image: Path | None
    T_B_E: np.ndarray | None
    T_C_T: np.ndarray | None
    datum: int | None = None
    role: str | None = None
    joints: np.ndarray | None = None


@dataclass(frozen=True)
class Dataset:
    """A validated dataset folder.

    Attributes:
        root: the folder.
        units: the file's ``units`` (translations here are already metres).
        camera: the given intrinsics, or None (calibrate them).
        target: the ``target`` object as written, lengths still in ``units``.
        views: the views, in file order.
        projection: largest orthonormality error of the printed rotations, per source
            (``robot_pose``, ``T_C_T``), before they were projected onto SO(3).
    """

    root: Path
    units: str
    camera: DatasetCamera | None
    target: dict[str, Any]
    views: tuple[DatasetView, ...]
    projection: dict[str, float] = field(default_factory=dict)

    @property
    def scale(self) -> float:
        """Metres per unit of the file."""
        return UNITS[self.units]

    @property
    def has_robot_poses(self) -> bool:
        """Whether the views carry robot poses (all do, or none: an intrinsics-only dataset)."""
        return all(v.T_B_E is not None for v in self.views)

    def projection_note(self) -> str | None:
        """One line on the printed rotations projected onto SO(3), or None when none were read."""
        if not self.projection:
            return None
        worst = ", ".join(f"{k} {v:.1e}" for k, v in self.projection.items())
        return f"printed rotations projected onto SO(3): largest orthonormality error {worst}"

    def image(self, view: DatasetView) -> np.ndarray:
        """The view's image as RGB uint8 (raises `DatasetError` naming the file)."""
        if view.image is None:
            raise DatasetError(f"views[{view.index}].image: this view has no image")
        bgr = cv2.imread(str(view.image), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"{view.image}: cannot read the image (views[{view.index}].image)")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def load_json(path: Path) -> dict[str, Any]:
    """A JSON file of these formats as a dict: UTF-8, valid JSON, finite numbers, bounded nesting,
    no key twice (`app.dataset.values.load_json_file`)."""
    return load_json_file(path, missing_hint=f" (a dataset folder holds {DATASET_FILE})")


def _camera(d: object) -> DatasetCamera:
    if not isinstance(d, dict):
        raise DatasetError("camera: expected an object with K, dist, width, height")
    for key in ("K", "dist", "width", "height"):
        if key not in d:
            raise DatasetError(f"camera.{key}: missing")
    unknown = sorted(set(d) - {"K", "dist", "width", "height", "nominal"})
    if unknown:
        raise DatasetError(f"camera.{unknown[0]}: unknown key")
    K = numbers(d["K"], (3, 3), "camera.K")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0 and K[2, 0] == 0):
        raise DatasetError("camera.K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    dist = numbers(d["dist"], (len(d["dist"]) if isinstance(d["dist"], list) else -1,), "camera.dist")
    if len(dist) not in (4, 5, 8):
        raise DatasetError(f"camera.dist: expected 4, 5 or 8 OpenCV coefficients, got {len(dist)}")
    dist = np.concatenate([dist, np.zeros(max(0, 5 - len(dist)))])
    size = []
    for key in ("width", "height"):
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 < v <= 100_000:
            raise DatasetError(f"camera.{key}: expected a positive integer (pixels), got {v!r}")
        size.append(v)
    check_intrinsics(K, size[0], size[1], "camera.K")
    nominal = d.get("nominal", False)
    if not isinstance(nominal, bool):
        raise DatasetError(f"camera.nominal: expected true or false, got {nominal!r}")
    return DatasetCamera(K, dist, size[0], size[1], nominal)


FOCAL_RANGE_PX = (1.0, 1e6)
"""Focal lengths accepted (px): a 1e12 or 1e-6 focal length made OpenCV's SQPnP fail an assertion."""


def check_intrinsics(K: np.ndarray, width: int, height: int, where: str) -> None:
    """Refuse intrinsics no camera has: focal lengths outside `FOCAL_RANGE_PX`, a principal point
    more than one image size outside the image (both in px)."""
    low, high = FOCAL_RANGE_PX
    for name, f in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not low <= f <= high:
            raise DatasetError(f"{where}: {name} = {f:g} px is outside {low:g}..{high:g} px")
    for name, c, size in (("cx", K[0, 2], width), ("cy", K[1, 2], height)):
        if not -size <= c <= 2 * size:
            raise DatasetError(f"{where}: {name} = {c:g} px is far outside the {width} x {height} image")


def _target(d: object, scale: float) -> dict[str, Any]:
    """Validated by `vision.targets.TargetSpec.from_json` (names the key); kept as written."""
    try:
        TargetSpec.from_json(d, scale)
    except TargetSpecError as exc:
        raise DatasetError(str(exc)) from None
    return dict(d)  # type: ignore[arg-type]


def _image_path(root: Path, name: object, where: str) -> Path:
    if not isinstance(name, str) or not name or name.startswith("/") or ".." in Path(name).parts:
        raise DatasetError(f"{where}: expected a file name inside the dataset folder, got {name!r}")
    p = root / name
    if not p.is_file():
        raise DatasetError(f"{p}: no such image ({where})")
    if not cv2.haveImageReader(str(p)):
        raise DatasetError(f"{p}: not an image OpenCV can read ({where})")
    return p


def _view(root: Path, k: int, v: object, scale: float, proj: dict[str, float]) -> DatasetView:
    where = f"views[{k}]"
    if not isinstance(v, dict):
        raise DatasetError(f"{where}: expected an object with robot_pose and image or T_C_T")
    unknown = sorted(set(v) - _VIEW_KEYS)
    if unknown:
        raise DatasetError(f"{where}.{unknown[0]}: unknown key")
    if "image" not in v and "T_C_T" not in v:
        raise DatasetError(f"{where}: needs an image or a T_C_T (target pose measured by another system)")
    T_B_E = None
    if "robot_pose" in v:
        T_B_E, e = parse_robot_pose(v["robot_pose"], scale, f"{where}.robot_pose")
        proj["robot_pose"] = max(proj.get("robot_pose", 0.0), e)
    elif "image" not in v:
        raise DatasetError(f"{where}.robot_pose: missing (a pose-only view needs its robot pose)")
    T_C_T = None
    if "T_C_T" in v:
        T = numbers(v["T_C_T"], (4, 4), f"{where}.T_C_T")
        T[:3, 3] *= scale
        T_C_T, e = rigid(T, f"{where}.T_C_T")
        proj["T_C_T"] = max(proj.get("T_C_T", 0.0), e)
    image = _image_path(root, v["image"], f"{where}.image") if "image" in v else None
    datum = v.get("datum")
    if datum is not None and datum not in (0, 1):
        raise DatasetError(f"{where}.datum: expected 0 (primary) or 1 (secondary), got {datum!r}")
    role = v.get("role")
    if role is not None and not isinstance(role, str):
        raise DatasetError(f"{where}.role: expected a string, got {role!r}")
    name = v.get("name") or (Path(v["image"]).name if image is not None else f"view_{k}")
    if not isinstance(name, str):
        raise DatasetError(f"{where}.name: expected a string, got {name!r}")
    joints = None
    if "joints" in v:
        joints = numbers(v["joints"], (5,), f"{where}.joints")
        joints[:3] *= scale  # the struts in the file's units; A and C in radians
        if np.abs(joints[3:]).max() > 4 * np.pi:
            raise DatasetError(f"{where}.joints: A and C are radians; {joints[3:].tolist()} looks like degrees")
    return DatasetView(k, name, image, T_B_E, T_C_T, datum, role, joints)


def read_dataset(root: str | os.PathLike[str], *, allow_outside_images: bool = False) -> Dataset:
    """Read and validate a dataset folder (raises `DatasetError` naming the key or file).

    Every image must resolve (symlinks followed) inside the folder, unless ``allow_outside_images``
    (``--allow-outside-images``): a dataset handed over by someone else must not make the tool
    read, measure and report files from elsewhere on this computer."""
    folder = Path(root)
    if not folder.is_dir():
        raise DatasetError(f"--dataset {folder}: not a folder")
    doc = load_json(folder / DATASET_FILE)
    if doc.get("format") != FORMAT:
        raise DatasetError(f"format: expected {FORMAT!r}, got {doc.get('format')!r}")
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise DatasetError(f"{unknown[0]}: unknown key")
    for key in ("units", "target", "views"):
        if key not in doc:
            raise DatasetError(f"{key}: missing")
    units = doc["units"]
    if not isinstance(units, str) or units not in UNITS:
        raise DatasetError(f"units: expected one of {', '.join(UNITS)}, got {units!r}")
    camera = _camera(doc["camera"]) if "camera" in doc else None
    target = _target(doc["target"], UNITS[units])
    views = doc["views"]
    if not isinstance(views, list) or not views:
        raise DatasetError("views: expected a non-empty list")
    proj: dict[str, float] = {}
    parsed = tuple(_view(folder, k, v, UNITS[units], proj) for k, v in enumerate(views))
    if not allow_outside_images:
        _refuse_images_outside(folder, parsed)
    posed = [v.T_B_E is not None for v in parsed]
    if any(posed) and not all(posed):
        k = posed.index(False)
        raise DatasetError(
            f"views[{k}].robot_pose: missing while other views have one (give every view its robot pose, or none "
            "for an intrinsics-only calibration)"
        )
    return Dataset(folder, units, camera, target, parsed, proj)


def _refuse_images_outside(folder: Path, views: tuple[DatasetView, ...]) -> None:
    root = Path(os.path.realpath(folder))
    for view in views:
        if view.image is None:
            continue
        real = Path(os.path.realpath(view.image))
        if root not in real.parents:
            raise DatasetError(
                f"views[{view.index}].image: {view.image.name} resolves to {real}, outside the dataset folder "
                "(a symlink?); copy it in, or pass --allow-outside-images"
            )


def replace_folder(
    out_dir: str | os.PathLike[str], fill: Callable[[Path], None], *, overwrite: bool, tool: str
) -> Path:
    """Create ``out_dir`` atomically: ``fill(tmp)`` writes the files, a manifest lists them, rename.

    ``overwrite`` replaces an existing non-empty folder only when every entry in it is listed
    in its manifest (the tool wrote it); a folder with anything else is refused, untouched.

    Raises:
        DatasetError: ``out_dir`` is a file, is non-empty without ``overwrite``, or holds files
            the tool did not write.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"--out {out}: exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise DatasetError(f"--out {out}: directory is not empty (pass --overwrite to replace it)")
        _check_ours(out, tool)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        fill(tmp)
        files = sorted(p.name for p in tmp.iterdir())
        (tmp / MANIFEST_FILE).write_text(json.dumps({"tool": tool, "files": files}, indent=1))
        os.chmod(tmp, 0o755)
        if out.exists():
            if any(out.iterdir()):  # an empty folder (made for the run) holds nothing to lose
                _check_ours(out, tool)  # again: nothing may have appeared meanwhile
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            out.rename(trash / "old")
            tmp.rename(out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _check_ours(out: Path, tool: str) -> None:
    """Refuse unless every entry of ``out`` is listed in the manifest ``tool`` wrote there."""
    entries = sorted(p.name for p in out.iterdir())
    try:
        manifest = json.loads((out / MANIFEST_FILE).read_text(encoding="utf-8"))
        listed = set(manifest["files"]) | {MANIFEST_FILE}
        if manifest.get("tool") != tool:
            raise ValueError
    except (OSError, ValueError, KeyError, TypeError):
        raise DatasetError(
            f"--out {out}: not written by {tool} (no {MANIFEST_FILE}); refusing to delete it, choose another folder"
        ) from None
    foreign = [e for e in entries if e not in listed or (out / e).is_dir()]
    if foreign:
        raise DatasetError(
            f"--out {out}: holds {len(foreign)} file(s) {tool} did not write ({foreign[0]}); refusing to delete them"
        )


def write_dataset_json(folder: Path, doc: dict[str, Any]) -> None:
    """Write ``dataset.json`` into a folder being built (`replace_folder`'s ``fill``)."""
    (folder / DATASET_FILE).write_text(json.dumps(doc, indent=1, allow_nan=False))


def write_dataset(
    out_dir: str | os.PathLike[str], doc: dict[str, Any], images: dict[str, bytes], *, overwrite: bool = False
) -> Path:
    """Write a dataset folder (``dataset.json`` + encoded images by file name), atomically."""

    def fill(tmp: Path) -> None:
        for name, data in images.items():
            (tmp / name).write_bytes(data)
        write_dataset_json(tmp, doc)

    return replace_folder(out_dir, fill, overwrite=overwrite, tool="trimule")
