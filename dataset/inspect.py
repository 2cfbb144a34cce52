"""Look inside a generated dataset: a contact sheet of labelled samples and a per-dataset summary.

Samples are read from the shards (what training reads), the models' boxes through the dataset reader
(``dataset.reader.BopDataset``, metres). Per sample the sheet shows two tiles: the RGB image
with the visible instance masks overlaid, each instance's 3D bounding box (models_info ``min_*``/``size_*``
read as metres, in the object frame) and object axes (x red, y green, z blue, from the object origin, half the
largest box side long) projected with ``K`` at ``T_cam_obj``; and the planar depth as a colour map (black =
no hit). A box that does not hug its object, or axes off its centre, is a label error one can see.

The summary (:func:`dataset_summary`) reads every ``meta.json`` (no images): images, instances, objects per
image, the visibility histogram and the range of object distances (z of ``T_cam_obj``); pixel depth ranges
come from the drawn samples.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from dataset.figures import pyplot, save_figure
from dataset.layout import DatasetLayout
from dataset.models import ModelInfo
from dataset.reader import BopDataset
from dataset.shards import ShardIndex, decode_sample, iter_shard_metas, read_shard, shard_files, shard_keys
from geometry.camera import project
from geometry.errors import DataError
from geometry.se3 import transform_points

VIS_BINS = np.linspace(0.0, 1.0, 11)
_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def _shard_keys(root: Path) -> dict[str, list[str]]:
    """shard file name -> sample keys, from the index (or the shard files when there is none)."""
    shards = DatasetLayout(root).shards
    if not shards.is_dir():
        raise FileNotFoundError(f"{shards} does not exist: is {root} a generated dataset?")
    index = ShardIndex.load(shards)
    if index.shards:
        return {name: e["keys"] for name, e in sorted(index.shards.items())}
    return {p.name: shard_keys(p) for p in shard_files(shards)}


def project_points(K: np.ndarray, T_cam_obj: np.ndarray, pts_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of object-frame points (N, 3) and their camera z (N,); a point at z <= 0 has no
    meaningful pixel (mask it with z)."""
    p = transform_points(T_cam_obj, pts_obj)
    return project(K, p), p[:, 2]


# ---------------------------------------------------------------- summary

def dataset_summary(root: str | os.PathLike) -> dict[str, Any]:
    """Counts and distributions over every sample's meta (see the module docstring)."""
    root = Path(root)
    per_image, vis, dist, obj_ids = [], [], [], set()
    for name in _shard_keys(root):
        for _, meta in iter_shard_metas(DatasetLayout(root).shard(name)):
            per_image.append(len(meta["instances"]))
            for ins in meta["instances"]:
                vis.append(ins["visib_fract"])
                dist.append(ins["T_cam_obj"][2][3])
                obj_ids.add(ins["obj_id"])
    per_image_a, vis_a, dist_a = np.asarray(per_image), np.asarray(vis), np.asarray(dist)
    if not len(per_image_a):
        raise DataError(f"{DatasetLayout(root).shards} holds no samples")
    return {
        "images": int(len(per_image_a)), "instances": int(per_image_a.sum()), "obj_ids_seen": len(obj_ids),
        "objects_per_image": {"mean": float(per_image_a.mean()), "min": int(per_image_a.min()),
                              "max": int(per_image_a.max())},
        "objects_per_image_counts": np.bincount(per_image_a).tolist(),
        "visibility_hist": {"bins": VIS_BINS.tolist(), "counts": np.histogram(vis_a, VIS_BINS)[0].tolist()},
        "object_distance_m": ({"min": float(dist_a.min()), "median": float(np.median(dist_a)),
                               "max": float(dist_a.max())} if len(dist_a) else None),
    }


def summary_lines(s: dict[str, Any]) -> list[str]:
    """The summary as printable lines."""
    opi = s["objects_per_image"]
    lines = [f"images: {s['images']}   instances: {s['instances']}   distinct obj_ids: {s['obj_ids_seen']}",
             f"objects per image: mean {opi['mean']:.1f}, min {opi['min']}, max {opi['max']}"]
    if s.get("object_distance_m"):
        d = s["object_distance_m"]
        lines.append(f"object distance (z of T_cam_obj): {d['min']:.3f} .. {d['max']:.3f} m, "
                     f"median {d['median']:.3f} m")
    if s.get("pixel_depth_m"):
        d = s["pixel_depth_m"]
        lines.append(f"pixel depth of the drawn samples: {d['min']:.3f} .. {d['max']:.3f} m "
                     f"({100 * d['valid_fraction']:.0f} % of pixels hit)")
    h = s["visibility_hist"]
    lines.append("visibility: " + "  ".join(f"{lo:.1f}-{hi:.1f}: {c}" for lo, hi, c in
                                           zip(h["bins"][:-1], h["bins"][1:], h["counts"])))
    return lines


# ---------------------------------------------------------------- samples

def pick_samples(root: str | os.PathLike, n: int = 16, seed: int | None = None) -> list[dict[str, Any]]:
    """``n`` decoded samples (see ``decode_sample``): evenly spaced over the dataset, or random with ``seed``."""
    root = Path(root)
    by_shard = _shard_keys(root)
    keys = [k for ks in by_shard.values() for k in ks]
    if not keys:
        raise DataError(f"{DatasetLayout(root).shards} holds no samples")
    n = min(n, len(keys))
    if seed is None:
        chosen = {keys[int(i)] for i in np.linspace(0, len(keys) - 1, n).round()}
    else:
        chosen = {keys[int(i)] for i in np.random.default_rng(seed).choice(len(keys), size=n, replace=False)}
    out = []
    for name, ks in by_shard.items():
        if chosen.isdisjoint(ks):
            continue
        out += [decode_sample(s) for s in read_shard(DatasetLayout(root).shard(name)) if s["__key__"] in chosen]
    return sorted(out, key=lambda s: s["__key__"])


def instance_colours(n: int) -> np.ndarray:
    """(n, 3) distinct RGB colours in [0, 1]: golden-ratio hues."""
    import colorsys

    return np.array([colorsys.hsv_to_rgb((0.13 + i * 0.618034) % 1.0, 0.85, 1.0) for i in range(n)]).reshape(n, 3)


def overlay_masks(rgb: np.ndarray, inst: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """RGB (H, W, 3) float in [0, 1] with instance i (inst == i + 1) tinted by ``instance_colours``."""
    img = rgb.astype(np.float64) / 255.0
    n = int(inst.max())
    if n:
        colours = np.vstack([np.zeros(3), instance_colours(n)])
        m = inst > 0
        img[m] = (1 - alpha) * img[m] + alpha * colours[inst[m]]
    return img


def draw_labels(ax, sample: dict[str, Any], models_info: dict[int, ModelInfo], min_visible_px: int = 20) -> int:
    """Project boxes and axes of the sample's instances onto ``ax`` (image coordinates); returns how many."""
    meta = sample["meta"]
    K = np.asarray(meta["K"])
    colours = instance_colours(len(meta["instances"]))
    drawn = 0
    for i, ins in enumerate(meta["instances"]):
        info = models_info.get(int(ins["obj_id"]))
        if info is None or ins["px_count_visib"] < min_visible_px:
            continue
        T = np.asarray(ins["T_cam_obj"])
        uv, z = project_points(K, T, info.box_corners())
        if (z <= 1e-3).any():
            continue
        for a, b in _EDGES:
            ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=colours[i], lw=0.8)
        half = 0.5 * float(info.box_size.max())
        axes_uv, _ = project_points(K, T, np.vstack([np.zeros(3), np.eye(3) * half]))
        for k, c in enumerate("rgb"):
            ax.plot(axes_uv[[0, k + 1], 0], axes_uv[[0, k + 1], 1], color=c, lw=1.4)
        drawn += 1
    return drawn


# ---------------------------------------------------------------- the sheet

def contact_sheet(root: str | os.PathLike, out: str | os.PathLike, n: int = 16, seed: int | None = None,
                  columns: int = 4) -> dict[str, Any]:
    """Draw ``n`` samples of the dataset at ``root`` and its summary into the PNG ``out``; returns the summary
    (with ``pixel_depth_m`` of the drawn samples and ``drawn_boxes``)."""
    plt = pyplot()
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset folder {root} does not exist")
    models_info = BopDataset(root).model_infos()
    summary = dataset_summary(root)
    samples = pick_samples(root, n, seed)
    depths = np.concatenate([s["depth"].ravel() for s in samples])
    valid = depths[depths > 0]
    summary["pixel_depth_m"] = ({"min": float(valid.min()), "max": float(valid.max()),
                                 "valid_fraction": float(len(valid) / len(depths))} if len(valid) else None)
    d_lo, d_hi = (np.percentile(valid, 1), np.percentile(valid, 99)) if len(valid) else (0.0, 1.0)

    columns = max(1, min(columns, len(samples)))
    rows = int(np.ceil(len(samples) / columns))
    h, w = samples[0]["depth"].shape
    tile = 3.4
    fig = plt.figure(figsize=(2 * columns * tile, rows * tile * h / w + 3.2))
    grid = fig.add_gridspec(rows + 1, 2 * columns, height_ratios=[tile * h / w] * rows + [3.0])
    cmap = plt.get_cmap("turbo").copy()
    cmap.set_bad("black")
    drawn = 0
    for k, s in enumerate(samples):
        r, c = divmod(k, columns)
        ax = fig.add_subplot(grid[r, 2 * c])
        ax.imshow(overlay_masks(s["rgb"], s["inst"]), interpolation="nearest")
        drawn += draw_labels(ax, s, models_info)
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_title(f"{s['__key__']}  {len(s['meta']['instances'])} inst", fontsize=7)
        ax.axis("off")
        ax = fig.add_subplot(grid[r, 2 * c + 1])
        ax.imshow(np.ma.masked_where(s["depth"] <= 0, s["depth"]), cmap=cmap, vmin=d_lo, vmax=d_hi,
                  interpolation="nearest")
        ax.set_title(f"depth {d_lo:.2f}-{d_hi:.2f} m", fontsize=7)
        ax.axis("off")
    summary["drawn_boxes"] = drawn
    _draw_summary(fig, grid[rows, :], summary)
    fig.suptitle(f"{root}", fontsize=9)
    save_figure(fig, out, bbox_inches="tight")
    return summary


def _draw_summary(fig, cell, summary: dict[str, Any]) -> None:
    sub = cell.subgridspec(1, 3, width_ratios=[1.6, 1, 1], wspace=0.3)
    ax = fig.add_subplot(sub[0])
    ax.axis("off")
    ax.text(0.0, 1.0, "\n".join(summary_lines(summary)[:-1]), va="top", ha="left", fontsize=8, family="monospace",
            transform=ax.transAxes, wrap=True)
    ax = fig.add_subplot(sub[1])
    h = summary["visibility_hist"]
    ax.bar(np.asarray(h["bins"][:-1]) + 0.05, h["counts"], width=0.09, color="tab:blue")
    ax.set_title("visible fraction of instances", fontsize=8)
    ax.set_xlim(0, 1)
    ax.tick_params(labelsize=7)
    ax = fig.add_subplot(sub[2])
    counts = summary["objects_per_image_counts"]
    ax.bar(np.arange(len(counts)), counts, width=0.8, color="tab:orange")
    ax.set_title("labelled objects per image", fontsize=8)
    ax.tick_params(labelsize=7)
