"""The asset library on disk: ``LIB/library.json`` plus ``LIB/assets/KEY/...``.

Schema of ``library.json`` (version 1)::

    {
      "version": 1,
      "assets": {
        KEY: {
          "key": str,              content hash of the source mesh (+ texture, + variant parameters)
          "category": str,         category tag, e.g. "mug"
          "source": str,           "builtin" | "folder" | "gso" | "bop" | "objaverse" | "texture_variant"
          "source_id": str,        id inside the source (relative path, uid, procedural name)
          "license": str | None,
          "files": {               paths relative to LIB
            "visual": str,         full-resolution normalized mesh (OBJ, with MTL and texture when textured)
            "texture": str | None, texture image used by "visual"
            "collision": str,      decimated copy (<= face budget), for physics and training renders (OBJ)
            "convex_parts": str | None,  convex decomposition (one OBJ, one object per part) for non-convex shapes
          },
          "diameter": float,       of the normalized mesh: 1.0 (unit diameter); metres once a dataset scales it
          "scale_to_unit": float,  factor that took the source mesh to unit diameter (source units / 1)
          "extents": [x, y, z],    axis-aligned bounding box size of the normalized mesh
          "watertight": bool,
          "convex": bool,          True when the shape is close to its convex hull (hull used for physics)
          "n_faces": int, "n_faces_collision": int,
          "split": "train" | "val",     stable: a seeded hash of the key
          "symmetries": {"symmetries_continuous": [{"axis": [..], "offset": [..]}],
                         "symmetries_discrete": [[16 floats], ...]}   BOP convention, object frame, metres
                                                                       of the normalized (unit-diameter) mesh
          "variant_of": str | None,     key of the original asset for texture variants
          "bop": {"dataset": str, "obj_id": int, "diameter_m": float, "models_info_diameter_mm": float}
                                   a BOP dataset's object only (source "bop"): its obj_id and true size; its
                                   frame is the BOP model's (not re-centred), its parts are all kept
          "vertex_colors": bool,   "bop" only: the visual OBJ carries the model's vertex colours
          "box_center": [x, y, z], "bop" only: the bounding box's centre in the (unit-diameter) object frame
          ... texture-variant fields (prompt, description, llm_backend, texture_backend, seed) when present
        }
      }
    }

The object frame of a normalized asset has its origin at the bounding-box centre.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from dataset.io import read_json, write_json
from dataset.tools import split_rank
from geometry.errors import DataError

LIBRARY_VERSION = 1
LIBRARY_FILE = "library.json"
REJECTED_FILE = "rejected.json"


def stable_split(key: str, val_fraction: float = 0.1, seed: int = 0) -> str:
    """'train' or 'val' from a hash of (seed, key): stable across runs, machines and library growth."""
    return "val" if split_rank(key, seed) < val_fraction else "train"


def has_symmetries(entry: dict[str, Any]) -> bool:
    """Whether a library entry lists any symmetry (continuous or discrete)."""
    sym = entry.get("symmetries") or {}
    return bool(sym.get("symmetries_continuous") or sym.get("symmetries_discrete"))


@dataclass
class Library:
    """In-memory view of a library folder. Mutate ``assets`` then call :meth:`save`."""

    root: Path
    assets: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def open(cls, root: str | Path, create: bool = False) -> "Library":
        """Open ``root``; with ``create`` an empty library is returned when there is none yet."""
        root = Path(root)
        path = root / LIBRARY_FILE
        if not path.exists():
            if create:
                return cls(root=root)
            raise FileNotFoundError(
                f"no asset library at {root} (missing {LIBRARY_FILE}); build one with "
                f"`python pipelines/prepare_assets.py --source builtin --assets {root}`")
        data = read_json(path, "asset library")
        if data.get("version") != LIBRARY_VERSION:
            raise DataError(f"{path}: field 'version' is {data.get('version')!r}, expected {LIBRARY_VERSION}")
        if not isinstance(data.get("assets"), dict):
            raise DataError(f"{path}: field 'assets' must be an object mapping key -> entry")
        return cls(root=root, assets=data["assets"])

    def save(self) -> None:
        """Write library.json atomically, keys sorted so the file diffs cleanly."""
        write_json(self.root / LIBRARY_FILE,
                   {"version": LIBRARY_VERSION, "assets": {k: self.assets[k] for k in sorted(self.assets)}})

    def path(self, key: str, role: str = "visual") -> Path | None:
        """Absolute path of one of an asset's files (``visual``, ``collision``, ``texture``, ``convex_parts``)."""
        rel = self.assets[key]["files"].get(role)
        return None if rel is None else self.root / rel

    def keys(self, split: str | None = None, originals_only: bool = False) -> list[str]:
        """Sorted keys, optionally filtered by split and excluding texture variants."""
        out = []
        for k in sorted(self.assets):
            e = self.assets[k]
            if split is not None and e.get("split") != split:
                continue
            if originals_only and e.get("variant_of"):
                continue
            out.append(k)
        return out

    def variants_of(self, key: str) -> list[str]:
        return sorted(k for k, e in self.assets.items() if e.get("variant_of") == key)

    def categories(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for e in self.assets.values():
            counts[e["category"]] = counts.get(e["category"], 0) + 1
        return dict(sorted(counts.items()))

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return (self.assets[k] for k in sorted(self.assets))

    def __len__(self) -> int:
        return len(self.assets)

    def balance_val_split(self, asymmetric: int, symmetric: int, seed: int = 0) -> dict[str, list[str]]:
        """Re-split the library so that val holds ``asymmetric`` originals without symmetries and ``symmetric``
        ones with some (the first of each kind in :func:`split_rank` order), every other original in train, and
        every texture variant in its original's split. A val set of mostly symmetric shapes measures little of
        rotation (up to symmetry, a can's error is only its axis' tilt); this keeps an evaluation honest.

        Raises ValueError when the library has too few of a kind. Returns the val keys by kind; call
        :meth:`save` to keep the split.
        """
        originals = self.keys(originals_only=True)
        kinds = {"asymmetric": [k for k in originals if not has_symmetries(self.assets[k])],
                 "symmetric": [k for k in originals if has_symmetries(self.assets[k])]}
        want = {"asymmetric": int(asymmetric), "symmetric": int(symmetric)}
        val: dict[str, list[str]] = {}
        for kind, keys in kinds.items():
            if want[kind] > len(keys):
                raise ValueError(f"{self.root}: asked for {want[kind]} {kind} val objects, the library has "
                                 f"{len(keys)}")
            val[kind] = sorted(sorted(keys, key=lambda k: split_rank(k, seed))[:want[kind]])
        chosen = {k for keys in val.values() for k in keys}
        for key, entry in self.assets.items():
            entry["split"] = "val" if (entry.get("variant_of") or key) in chosen else "train"
        return val

    def load_rejected(self) -> dict[str, Any]:
        path = self.root / REJECTED_FILE
        return read_json(path, "rejected list") if path.exists() else {}

    def save_rejected(self, rejected: dict[str, Any]) -> None:
        write_json(self.root / REJECTED_FILE, dict(sorted(rejected.items())))
