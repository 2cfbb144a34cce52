"""Asset sources: small adapters that list meshes with a category tag, an id and a licence.

Each adapter returns a list of :class:`SourceAsset` (plain, picklable data); the library builder loads and
normalizes them in worker processes. Select one with ``"builtin"``, ``"folder:DIR"``, ``"gso:DIR"``,
``"bop:DIR"`` or ``"objaverse"`` (see :func:`list_source`).
"""
from __future__ import annotations

import csv
import gzip
import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from dataset.ply import ply_texture_name
from geometry.errors import ConfigError, DataError

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
PROCEDURAL_VERSION = 1  # bump when the generator changes shapes, so keys (content hashes) change too


@dataclass(frozen=True)
class BopObject:
    """What a BOP dataset says of one of its objects: ``obj_id``, the dataset's name (its folder's) and the
    object's ``models_info.json`` entry as stored (JSON text: mm, BOP's symmetries)."""

    dataset: str
    obj_id: int
    info_json: str

    @property
    def info(self) -> dict:
        return json.loads(self.info_json)


@dataclass(frozen=True)
class SourceAsset:
    """One mesh offered by a source. Exactly one of ``mesh_path`` or ``procedural`` is set."""

    source: str
    source_id: str
    category: str
    license: str | None = None
    mesh_path: str | None = None
    texture_path: str | None = None
    procedural: tuple[str, int] | None = None  # (category, seed) of assets.procedural
    fuse_parts: bool = False                   # fragmented model: alpha-wrap instead of keeping one part
    bop: BopObject | None = None               # a BOP dataset's object: kept as it is (frame, size, obj_id)

    def content_key(self) -> str:
        """Content hash (16 hex chars) of what makes this asset: file bytes, or generator inputs."""
        h = hashlib.sha256()
        if self.bop is not None:
            h.update(f"bop:{self.bop.dataset}:{self.bop.obj_id}:{self.bop.info_json}".encode())
        if self.procedural is not None:
            h.update(f"procedural:v{PROCEDURAL_VERSION}:{self.procedural[0]}:{self.procedural[1]}".encode())
        else:
            h.update(Path(self.mesh_path).read_bytes())
            for companion in _companion_files(Path(self.mesh_path), self.texture_path):
                h.update(companion.name.encode())
                h.update(companion.read_bytes())
        h.update(f"fuse={self.fuse_parts}".encode())
        return h.hexdigest()[:16]


def _companion_files(mesh_path: Path, texture_path: str | None) -> list[Path]:
    """Files that change the asset's look: the texture and an OBJ's MTL."""
    out = []
    if texture_path:
        out.append(Path(texture_path))
    if mesh_path.suffix.lower() == ".obj":
        mtl = mesh_path.with_suffix(".mtl")
        if mtl.exists():
            out.append(mtl)
    return [p for p in out if p.exists()]


# --------------------------------------------------------------------------------------------- builtin
# pybullet_data meshes worth having: (relative path, category, fuse fragmented parts)
_PYBULLET_MESHES = [
    ("duck.obj", "duck", False),
    ("teddy2_VHACD_CHs.obj", "teddy_bear", True),
    ("bunny.obj", "figurine", False),
    ("objects/mug.obj", "mug", True),
    ("lego/lego.obj", "block", True),
    ("soccerball.obj", "ball", False),
    ("torus/torus_textured.obj", "donut", False),
    ("domino/domino.obj", "domino", False),
    ("jenga/jenga.obj", "block", False),
    ("tray/tray_textured.obj", "tray", True),
    ("toys/concave_box.obj", "toy", False),
    ("toys/cylinder.obj", "toy", False),
    ("toys/prism.obj", "toy", False),
    ("toys/shape_sorter.obj", "toy", False),
]
PYBULLET_LICENSE = "zlib (pybullet_data, Bullet Physics)"


def _texture_from_mtl(obj_path: Path) -> str | None:
    mtl = obj_path.with_suffix(".mtl")
    if not mtl.exists():
        return None
    for line in mtl.read_text(errors="replace").splitlines():
        parts = line.strip().split()
        if len(parts) >= 2 and parts[0] == "map_Kd":
            tex = obj_path.parent / parts[-1]
            return str(tex) if tex.exists() else None
    return None


def builtin_assets(n_per_category: int = 13, n_blobs: int = 24) -> list[SourceAsset]:
    """The offline default: pybullet_data meshes, a fixed sample of its random blobs, and procedural objects."""
    import pybullet_data

    from assets.procedural import builtin_catalogue

    root = Path(pybullet_data.getDataPath())
    meshes = []
    for rel, category, fuse in _PYBULLET_MESHES:
        path = root / rel
        if path.exists():
            meshes.append(SourceAsset("builtin", f"pybullet_data/{rel}", category, PYBULLET_LICENSE, str(path),
                                      _texture_from_mtl(path), fuse_parts=fuse))
    blob_dir = root / "random_urdfs"
    blobs = sorted(p for p in blob_dir.glob("*/*.obj")) if blob_dir.exists() else []
    step = max(1, len(blobs) // max(n_blobs, 1))
    meshes += [SourceAsset("builtin", f"pybullet_data/random_urdfs/{path.name}", "blob", PYBULLET_LICENSE, str(path))
               for path in blobs[::step][:n_blobs]]
    catalogue = builtin_catalogue(n_per_category)
    categories = sorted({c for c, _ in catalogue})
    rounds: dict[str, list[int]] = {c: sorted(s for cc, s in catalogue if cc == c) for c in categories}
    procedural = [SourceAsset("builtin", f"procedural/{c}/{rounds[c][r]:04d}", c, "MIT (this project)",
                              procedural=(c, rounds[c][r]))
                  for r in range(max(len(v) for v in rounds.values())) for c in categories if r < len(rounds[c])]
    # interleave so that --limit N gives a mix of every category and of the pybullet meshes
    out: list[SourceAsset] = []
    block = len(categories)
    for i in range(0, max(len(procedural), block * len(meshes)), block):
        out += procedural[i:i + block]
        if i // block < len(meshes):
            out.append(meshes[i // block])
    return out


# ---------------------------------------------------------------------------------------------- folder
def _read_tag_table(root: Path) -> dict[str, str]:
    """Optional sidecar ``tags.csv`` (columns path,category) or ``tags.json`` ({path_or_stem: category})."""
    tags: dict[str, str] = {}
    csv_path, json_path = root / "tags.csv", root / "tags.json"
    if csv_path.exists():
        with csv_path.open(newline="") as f:
            reader = csv.DictReader(f)
            if not reader.fieldnames or not {"path", "category"} <= set(reader.fieldnames):
                raise DataError(f"{csv_path}: expected a header with columns 'path' and 'category', "
                                 f"got {reader.fieldnames}")
            for row in reader:
                tags[row["path"].strip()] = row["category"].strip()
    if json_path.exists():
        data = json.loads(json_path.read_text())
        if not isinstance(data, dict):
            raise DataError(f"{json_path}: expected an object mapping mesh path or name -> category")
        tags.update({str(k): str(v) for k, v in data.items()})
    return tags


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_") or "object"


def folder_assets(directory: str | Path) -> list[SourceAsset]:
    """Every mesh file under ``directory``; tag from tags.csv/tags.json, else the parent folder's name."""
    root = _existing_dir(directory, "folder")
    tags = _read_tag_table(root)
    out = []
    for path in sorted(p for p in root.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file()):
        rel = path.relative_to(root).as_posix()
        category = tags.get(rel) or tags.get(path.stem)
        if category is None:
            category = path.parent.name if path.parent != root else path.stem
        texture = _texture_from_mtl(path) if path.suffix.lower() == ".obj" else None
        out.append(SourceAsset("folder", rel, _slug(category), None, str(path), texture))
    return out


# ------------------------------------------------------------------------------------------------- gso
_GSO_WORDS = ("mug", "cup", "bowl", "plate", "bottle", "jar", "can", "box", "shoe", "toy", "ball", "book", "pan",
              "pot", "teapot", "vase", "basket", "lamp", "hat", "bag", "doll", "figure", "car", "truck", "block")


def _gso_category(name: str, metadata: Path) -> str:
    """GSO has no tags: use a `categories` entry of metadata.pbtxt when present, else a known word of the name."""
    if metadata.exists():
        m = re.search(r'categories\s*\{[^}]*first:\s*"([^"]+)"', metadata.read_text(errors="replace"))
        if m:
            return _slug(m.group(1))
    words = _slug(name).split("_")
    for w in reversed(words):
        for cand in _GSO_WORDS:
            if w == cand or w == cand + "s":
                return cand
    return "object"


def gso_assets(directory: str | Path) -> list[SourceAsset]:
    """Google Scanned Objects: ``NAME/meshes/model.obj`` with ``NAME/materials/textures/texture.png``."""
    root = _existing_dir(directory, "gso")
    out = []
    for model in sorted(root.glob("*/meshes/model.obj")):
        obj_dir = model.parent.parent
        texture = obj_dir / "materials" / "textures" / "texture.png"
        out.append(SourceAsset("gso", obj_dir.name, _gso_category(obj_dir.name, obj_dir / "metadata.pbtxt"),
                               "CC-BY 4.0 (Google Scanned Objects)", str(model),
                               str(texture) if texture.exists() else None))
    if not out:
        raise DataError(f"gso source {root}: no NAME/meshes/model.obj found (is this the Google Scanned Objects layout?)")
    return out


# ------------------------------------------------------------------------------------------------- bop
BOP_MODEL_FOLDERS = ("models", "models_eval", "models_cad")


def bop_assets(directory: str | Path, models: str = "models") -> list[SourceAsset]:
    """The objects of a BOP dataset: ``DIR/{models}/obj_{obj_id:06d}.ply`` (mm, vertex colours or a texture named
    by ``comment TextureFile``) with ``models_info.json`` (that folder's, else ``DIR/models/``'s).

    Each keeps its obj_id, its frame and its true size, and its symmetries (``symmetries_discrete`` and
    ``symmetries_continuous``) go into the library entry; the category is ``tags.json`` / ``tags.csv``'s in the
    models folder (keys: obj_id, file name or stem), else ``object``. All are tagged with the dataset's name (the
    folder's).
    """
    root = _existing_dir(directory, "bop")
    if models not in BOP_MODEL_FOLDERS:
        raise ConfigError(f"--models: expected one of {', '.join(BOP_MODEL_FOLDERS)}, got {models!r}")
    folder = root / models
    if not folder.is_dir():
        present = [m for m in BOP_MODEL_FOLDERS if (root / m).is_dir()]
        raise DataError(f"bop source {root}: no {models}/ folder" + (f" (it has {', '.join(present)})" if present
                                                                      else " (is this a BOP dataset folder?)"))
    info_path = next((p for p in (folder / "models_info.json", root / "models" / "models_info.json") if p.is_file()),
                     None)
    if info_path is None:
        raise DataError(f"bop source {root}: {folder / 'models_info.json'} not found (BOP lists each object's "
                        "diameter and symmetries there)")
    try:
        infos = {int(k): v for k, v in json.loads(info_path.read_text()).items()}
    except (ValueError, AttributeError) as exc:
        raise DataError(f"{info_path}: expected a JSON object mapping obj_id -> entry ({exc})") from None
    tags = _read_tag_table(folder)
    out = []
    for obj_id in sorted(infos):
        ply = folder / f"obj_{obj_id:06d}.ply"
        if not ply.is_file():
            raise DataError(f"{info_path} lists obj_id {obj_id}, but {ply} does not exist")
        category = tags.get(str(obj_id)) or tags.get(ply.name) or tags.get(ply.stem) or "object"
        out.append(SourceAsset("bop", f"{root.name}/{models}/{ply.name}", _slug(category), None, str(ply),
                               _ply_texture(ply),
                               bop=BopObject(root.name, obj_id, json.dumps(infos[obj_id], sort_keys=True))))
    if not out:
        raise DataError(f"{info_path}: lists no object")
    return out


def _ply_texture(ply: Path) -> str | None:
    """The texture file a PLY's header names (``comment TextureFile NAME``, BOP's convention), when it exists."""
    name = ply_texture_name(ply)
    tex = ply.parent / name if name else None
    return str(tex) if tex is not None and tex.is_file() else None


# ------------------------------------------------------------------------------------------- objaverse
def objaverse_cache_dir() -> Path:
    """Where the ``objaverse`` package keeps its files (``~/.objaverse/hf-objaverse-v1`` unless overridden)."""
    env = os.environ.get("OBJAVERSE_CACHE")
    if env:
        return Path(env)
    try:
        import objaverse

        return Path(objaverse._VERSIONED_PATH)
    except ImportError:
        return Path.home() / ".objaverse" / "hf-objaverse-v1"


def objaverse_assets(cache_dir: str | Path | None = None, download: bool = False,
                     categories: list[str] | None = None, per_category: int | None = None) -> list[SourceAsset]:
    """Objaverse-LVIS objects with their LVIS category as tag.

    Offline (the default) it reads ``lvis-annotations.json.gz``, ``object-paths.json.gz`` and ``glbs/`` from the
    cache and lists only objects already there. With ``download=True`` it asks the ``objaverse`` package to fetch
    the annotations and missing objects first (needs a network and ``pip install -e '.[objaverse]'``).
    """
    cache = Path(cache_dir) if cache_dir else objaverse_cache_dir()
    lvis_path, paths_path = cache / "lvis-annotations.json.gz", cache / "object-paths.json.gz"
    lvis = _read_gz_json(lvis_path) if lvis_path.exists() else None
    if lvis is None and not download:
        raise FileNotFoundError(
            f"objaverse source: no LVIS annotations at {lvis_path}. Run with --download on a machine with a network "
            f"(pip install -e '.[objaverse]'), or set OBJAVERSE_CACHE to a folder holding an Objaverse cache.")
    selected = _select_lvis(lvis, categories, per_category) if lvis is not None else None
    if download:
        selected = _download_objaverse(cache, categories, per_category)
        lvis = _read_gz_json(lvis_path)
    object_paths = _read_gz_json(paths_path) if paths_path.exists() else {}
    out = []
    for category, uid in selected:
        rel = object_paths.get(uid)
        path = cache / rel if rel else next(iter(cache.glob(f"glbs/*/{uid}.glb")), None)
        if path is not None and Path(path).exists():
            out.append(SourceAsset("objaverse", uid, _slug(category), _objaverse_license(cache, uid), str(path)))
    return out


def _read_gz_json(path: Path):
    with gzip.open(path, "rt") as f:
        return json.load(f)


def _select_lvis(lvis: dict[str, list[str]], categories: list[str] | None,
                 per_category: int | None) -> list[tuple[str, str]]:
    cats = sorted(lvis) if not categories else [c for c in categories if c in lvis]
    return [(c, uid) for c in cats for uid in sorted(lvis[c])[:per_category]]


def _objaverse_license(cache: Path, uid: str) -> str | None:
    """Licence from the package's per-chunk metadata when it is cached (no download)."""
    for meta in sorted(cache.glob("metadata/*.json.gz")):
        entry = _read_gz_json(meta).get(uid)
        if entry is not None:
            return entry.get("license")
    return None


def _download_objaverse(cache: Path, categories, per_category) -> list[tuple[str, str]]:
    try:
        import objaverse
    except ImportError as exc:
        raise ImportError("the objaverse source needs the 'objaverse' extra: pip install -e '.[objaverse]'") from exc
    objaverse._VERSIONED_PATH = str(cache)
    lvis = objaverse.load_lvis_annotations()
    selected = _select_lvis(lvis, categories, per_category)
    objaverse.load_objects([uid for _, uid in selected], download_processes=min(8, os.cpu_count() or 1))
    return selected


# ------------------------------------------------------------------------------------------------ entry
def _existing_dir(directory: str | Path, source: str) -> Path:
    root = Path(directory).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(f"{source} source: folder {root} does not exist or is not a directory")
    return root


SOURCES: dict[str, Callable[..., list[SourceAsset]]] = {
    "builtin": builtin_assets, "folder": folder_assets, "gso": gso_assets, "bop": bop_assets,
    "objaverse": objaverse_assets,
}


def list_source(spec: str, **kwargs) -> list[SourceAsset]:
    """Assets of a source named ``builtin``, ``folder:DIR``, ``gso:DIR``, ``bop:DIR`` or ``objaverse[:CACHE_DIR]``."""
    name, _, arg = spec.partition(":")
    if name not in SOURCES:
        raise ConfigError(f"unknown asset source {spec!r}; expected one of builtin, folder:DIR, gso:DIR, bop:DIR, "
                          "objaverse[:CACHE]")
    if name in ("folder", "gso", "bop"):
        if not arg:
            raise ConfigError(f"source {name!r} needs a folder: --source {name}:DIR")
        return SOURCES[name](arg, **kwargs)
    if name == "objaverse":
        return objaverse_assets(arg or None, **kwargs)
    return SOURCES[name](**kwargs)
