"""Evaluation of pose estimation and tracking on a BOP-format dataset (``pipelines/evaluate.py`` calls this).

Estimation (:func:`evaluate`, ``track=False``): every target of the dataset (``test_targets_bop19.json``
when present, else every ground-truth instance with ``visib_fract >= min_visib_fract``; with
``split``, only the objects of that split in ``objects.json``) is estimated with
:meth:`PoseEstimator.register_observation` from its detection:

* ``detections="gt"``: the ground-truth visible mask (``mask_visib``), else its ``bbox_visib``;
* ``detections=FILE``: a BOP default-detections JSON; a target takes the detection of its object
  in its image whose box overlaps its ground-truth ``bbox_visib`` most (highest score when the
  dataset has no boxes); a target without a detection counts as a failure (errors infinite).

Tracking (``track=True``): each scene is a sequence (views = frames); the objects visible in the
first frame are initialised from their ground-truth poses and tracked with :class:`PoseTracker`
through the remaining frames (``max_frames``); errors are computed on every later frame where the
object is visible (``visib_fract >= min_visib_fract``). With ``loss_threshold``, lost objects are
re-registered from their ground-truth masks (the ``gt`` detections).

Errors per estimate (metres unless noted; :mod:`geometry.metrics`): ADD, ADD-S, rotation error
(degrees, the smallest over the object's symmetries), translation error, MSSD, MSPD (pixels) and
VSD (10 taus), on at most ``max_points`` model vertices (an evenly spaced subset). Summaries: AUC of
ADD and ADD-S up to 0.1 m (YCB-Video protocol), ADD-0.1d and ADD-S-0.1d recall, mean and median
rotation and translation errors, BOP'19 AR_VSD / AR_MSSD / AR_MSPD / AR. Fractions are in [0, 1].

Outputs in ``out``:

* ``fpsynth_{dataset}-{split}.csv``: estimates in the BOP results format (:mod:`dataset.results`);
* ``metrics.json``: ``{"mode", "dataset", "n_targets", "n_estimated", "metrics": {...}, "per_object": {...},
  "failures": [...], "settings": {...}, "gt_rotations_projected"}`` (tracking adds ``"per_frame"`` and
  ``"tracking_hz"``; ``gt_rotations_projected``: the reader's count and largest deviation of ground-truth
  rotations it projected onto SO(3), :attr:`dataset.reader.BopDataset.projected_rotations`, or null);
* ``per_object.csv`` and ``per_object.md``: the summary per obj_id;
* ``errors.csv``: one row per target (tracking: per frame and object);
* ``overlays/{scene:06d}_{im:06d}.png``: ground-truth contours in green, estimates in magenta.

Device: ``device="auto"`` (the default) runs on CUDA when torch sees a GPU, else on the CPU; the first log
line says which, with the work per target (hypotheses x iterations). Progress: ``progress=True`` shows a tqdm
bar over targets (tracking: frames) with the running mean ADD-S and its AUC; without it, ``log`` gets a line
per image (tracking: every 10 frames) with the same running numbers.
"""
from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import torch
from PIL import Image
from scipy.spatial import cKDTree

from geometry.metrics import (BOP19_VSD_TAUS, add, add_recall, adds, auc, bop19_average_recall, mspd, mssd,
                              symmetry_transforms, vsd)
from geometry.rotations import symmetric_distance
from dataset.reader import BopDataset, Target
from dataset.results import box_iou, detection_to_mask_or_box, read_detections, write_bop_csv
from inference.estimator import PoseEstimator
from inference.inputs import InputError, MeshModel, load_mesh
from inference.overlay import ESTIMATE_COLOR, GT_COLOR, draw_contours
from inference.tracker import PoseTracker

METHOD = "fpsynth"
"""Method name in the results file name (BOP: ``{method}_{dataset}-{split}.csv``)."""

Log = Callable[[str], None]


@dataclass
class _Object:
    """Per-object evaluation data: model, metric points (m), their k-d tree, symmetries (S, 4, 4) m, diameter (m),
    and the mesh the estimator is given (the model itself unless ``evaluate(models=...)`` names another)."""

    model: MeshModel
    pts: np.ndarray
    tree: cKDTree
    symmetries: np.ndarray
    diameter: float
    info: dict
    estimate_model: MeshModel


class _Objects:
    """Lazily built :class:`_Object` per obj_id; ``models``: meshes to estimate with, by obj_id."""

    def __init__(self, ds: BopDataset, max_points: int, models: Mapping[int, Any] | None = None):
        self.ds, self.max_points, self._cache = ds, max_points, {}
        self.models = {int(k): load_mesh(m) for k, m in (models or {}).items()}

    def __getitem__(self, obj_id: int) -> _Object:
        if obj_id not in self._cache:
            model = self.ds.model(obj_id)
            v = model.vertices
            if len(v) > self.max_points:
                v = v[np.linspace(0, len(v) - 1, self.max_points).astype(np.int64)]
            info = self.ds.models_info[obj_id]
            self._cache[obj_id] = _Object(model, v, cKDTree(v), symmetry_transforms(info), self.ds.diameter(obj_id), info,
                                          self.models.get(int(obj_id), model))
        return self._cache[obj_id]


# ------------------------------------------------------------------------------------------- errors


def pose_errors(T_est: np.ndarray | None, T_gt: np.ndarray, obj: _Object, K: np.ndarray, depth: np.ndarray,
                estimator: PoseEstimator) -> dict[str, Any]:
    """Errors of one estimate (see the module docstring); infinite (VSD 1) when ``T_est`` is None."""
    n_tau = len(BOP19_VSD_TAUS)
    if T_est is None:
        return {"add": math.inf, "adds": math.inf, "rot_deg": math.inf, "trans_m": math.inf, "mssd": math.inf,
                "mspd": math.inf, "vsd": [1.0] * n_tau}
    R, t, Rg, tg = T_est[:3, :3], T_est[:3, 3], T_gt[:3, :3], T_gt[:3, 3]
    try:
        mspd_px = float(mspd(R, t, Rg, tg, obj.pts, K, obj.symmetries))
    except ValueError:  # model points behind the camera: no projection distance, a failed estimate
        mspd_px = math.inf
    key = estimator.renderer.add(obj.model)
    rot = symmetric_distance(Rg, R, obj.symmetries[:, :3, :3])
    return {
        "add": float(add(R, t, Rg, tg, obj.pts)),
        "adds": float(adds(R, t, Rg, tg, obj.pts, obj.tree)),
        "rot_deg": float(np.degrees(rot)),
        "trans_m": float(np.linalg.norm(t - tg)),
        "mssd": float(mssd(R, t, Rg, tg, obj.pts, obj.symmetries)),
        "mspd": mspd_px,
        "vsd": [float(x) for x in vsd(depth, K, R, t, Rg, tg, estimator.renderer.backend, key, obj.diameter)],
    }


def summarise(records: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Summary metrics of error records (``pose_errors`` output plus ``diameter`` m and ``width`` px)."""
    if not records:
        return {"n": 0}
    col = {k: np.array([r[k] for r in records], dtype=np.float64) for k in
           ("add", "adds", "rot_deg", "trans_m", "mssd", "mspd", "diameter", "width")}
    ok = np.isfinite(col["add"])
    ar = bop19_average_recall(np.array([r["vsd"] for r in records]), col["mssd"], col["mspd"], col["diameter"],
                              col["width"])

    def stat(fn, values):
        return float(fn(values)) if values.size else math.nan

    return {
        "n": len(records),
        "n_estimated": int(ok.sum()),
        "ADD_AUC": auc(col["add"]),
        "ADD-S_AUC": auc(col["adds"]),
        "ADD_0.1d": add_recall(col["add"], col["diameter"]),
        "ADD-S_0.1d": add_recall(col["adds"], col["diameter"]),
        "rot_err_deg_mean": stat(np.mean, col["rot_deg"][ok]),
        "rot_err_deg_median": float(np.median(col["rot_deg"])),
        "trans_err_mm_mean": stat(np.mean, col["trans_m"][ok] * 1000.0),
        "trans_err_mm_median": float(np.median(col["trans_m"]) * 1000.0),
        **ar,
    }


# --------------------------------------------------------------------------------------- evaluation


def evaluate(
    dataset: str | Path,
    refiner: str | Path | None,
    ranker: str | Path | None,
    out: str | Path,
    *,
    estimator: PoseEstimator | None = None,
    split: str | None = None,
    detections: str | Path = "gt",
    track: bool = False,
    max_targets: int | None = None,
    max_frames: int | None = None,
    device: str = "auto",
    n_views: int | None = None,
    n_inplane: int | None = None,
    iterations: int | None = None,
    track_iterations: int | None = None,
    loss_threshold: float | None = None,
    batch_size: int | None = None,
    scenes_dir: str | None = None,
    min_visib_fract: float = 0.1,
    max_points: int = 2000,
    max_overlays: int = 10,
    log: Log | None = None,
    progress: bool = False,
    models: Mapping[int, Any] | None = None,
) -> dict[str, Any]:
    """Evaluate estimation (or tracking) on ``dataset`` and write the outputs to ``out``; returns ``metrics.json``'s dict.

    ``refiner`` and ``ranker`` are exported model folders, unused when ``estimator`` is given.
    ``max_targets`` caps the targets (tracking: the objects per sequence); ``max_frames`` the
    frames per sequence. ``device``: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"`` or
    ``"cuda:N"``. ``n_views``, ``n_inplane``, ``iterations``, ``track_iterations``: None takes the networks'
    preprocessing profile's (``posenet.profiles``; ``fpsynth``: 42, 12, 5, 1). Other arguments: see the module
    docstring and :class:`PoseEstimator`. ``models``: meshes the estimator is given instead of the dataset's, by
    obj_id (anything ``load_mesh`` takes: a reconstructed ``ModelFreeObject``, a mesh file in metres); the errors
    are still measured with the dataset's models, so a reconstruction is scored against the ground truth.
    """
    ds = BopDataset(dataset, scenes_dir)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    estimator, why = _estimator(estimator, refiner, ranker, device, n_views=n_views, n_inplane=n_inplane,
                                iterations=iterations, batch_size=batch_size)
    if track_iterations is None:
        track_iterations = estimator.profile.track_iterations
    obj_ids = ds.split_objects(split) if split else None
    settings = {"dataset": str(ds.root), "scenes_dir": ds.scenes_dir.name, "split": split, "detections": str(detections),
                "n_views": estimator.n_views, "n_inplane": estimator.n_inplane, "iterations": estimator.iterations,
                "hypotheses": len(estimator.rotations), "device": str(estimator.device),
                "refiner": None if refiner is None else str(refiner), "ranker": None if ranker is None else str(ranker),
                "min_visib_fract": min_visib_fract, "max_points": max_points,
                "estimate_models": sorted(int(k) for k in (models or {}))}
    objects = _Objects(ds, max_points, models)
    on = f"on {estimator.device}" + (f" ({why})" if why else "")
    if track:
        settings.update(track_iterations=track_iterations, loss_threshold=loss_threshold, max_frames=max_frames)
        if log:
            log(f"tracking {ds.name} {on}: {track_iterations} refinement iteration(s) per object and frame")
        result = _track(ds, estimator, objects, out, obj_ids, max_targets, max_frames, track_iterations,
                        loss_threshold, min_visib_fract, max_overlays, log, progress)
    else:
        targets = ds.targets(obj_ids, min_visib_fract)
        if max_targets is not None:
            targets = targets[:max_targets]
        if not targets:
            raise ValueError(f"{ds.root}: no targets to evaluate (split={split!r}, min_visib_fract={min_visib_fract})")
        dets = None if str(detections) == "gt" else read_detections(detections)
        if log:
            log(f"estimating {len(targets)} target(s) of {ds.name} {on}: {len(estimator.rotations)} hypotheses "
                f"({estimator.n_views} views x {estimator.n_inplane} in-plane) x {estimator.iterations} refinement "
                "iteration(s) each")
        result = _estimate(ds, estimator, objects, out, targets, dets, max_overlays, log, progress)
    return _write_report(out, ds, result, settings, track)


def _estimator(estimator: PoseEstimator | None, refiner: str | Path | None, ranker: str | Path | None, device: str,
               **kwargs: Any) -> tuple[PoseEstimator, str | None]:
    """The estimator to evaluate and why it runs on its device (None: as asked): ``estimator`` itself, or one
    loaded from the exported ``refiner`` and ``ranker`` folders on ``device`` with ``kwargs``."""
    device, why = resolve_device(device)
    if estimator is not None:
        return estimator, None  # a given estimator runs where it was built
    if refiner is None or ranker is None:
        raise ValueError("evaluate: give exported refiner and ranker folders, or an estimator")
    return PoseEstimator.from_pretrained(refiner, ranker, device=device, **kwargs), why


def _write_report(out: Path, ds: BopDataset, result: dict[str, Any], settings: dict[str, Any], track: bool
                  ) -> dict[str, Any]:
    """Write a run's BOP results CSV, ``metrics.json`` (whose dict is returned), ``errors.csv`` and per-object
    tables from ``result`` (``_estimate`` / ``_track`` output: ``records``, ``rows`` and summary entries)."""
    records, rows = result.pop("records"), result.pop("rows")
    csv_path = write_bop_csv(out / f"{METHOD}_{ds.name}.csv", rows)
    per_object = {str(o): summarise([r for r in records if r["obj_id"] == o])
                  for o in sorted({r["obj_id"] for r in records})}
    summary = {"mode": "tracking" if track else "estimation", "dataset": ds.name, "n_targets": len(records),
               "n_estimated": sum(math.isfinite(r["add"]) for r in records), "metrics": summarise(records),
               "per_object": per_object, **result, "csv": csv_path.name, "settings": settings,
               "gt_rotations_projected": ds.projected_rotations}
    (out / "metrics.json").write_text(json.dumps(_finite(summary), indent=2) + "\n")
    _write_errors(out / "errors.csv", records)
    _write_per_object(out, per_object)
    return summary


def resolve_device(device: str) -> tuple[str, str | None]:
    """``(device, why)``: ``"auto"`` becomes ``"cuda"`` when torch sees a GPU, else ``"cpu"`` (``why`` says so);
    any other value is returned as given (``why`` None) and checked by :class:`PoseEstimator`."""
    if str(device) != "auto":
        return str(device), None
    if torch.cuda.is_available():
        return "cuda", f"device auto: CUDA GPU {torch.cuda.get_device_name(0)}"
    return "cpu", "device auto: no CUDA GPU"


class _Progress:
    """A tqdm bar (``enabled``) or nothing, with the running mean ADD-S (mm) and ADD-S AUC of the records so far."""

    def __init__(self, total: int, unit: str, enabled: bool):
        self.bar = None
        self.adds: list[float] = []
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit=unit, desc="evaluate", dynamic_ncols=True)

    def running(self) -> str:
        """``ADD-S 12.3 mm (mean of 10 estimated), AUC 45.6 %`` over the records so far."""
        a = np.asarray(self.adds, dtype=np.float64)
        ok = a[np.isfinite(a)]
        if not a.size:
            return "ADD-S -"
        mean = f"{1000.0 * ok.mean():.1f} mm" if ok.size else "-"
        return f"ADD-S {mean} (mean of {ok.size} estimated), AUC {100.0 * auc(a):.1f} %"

    def update(self, n: int, adds: Iterable[float]) -> None:
        self.adds.extend(float(x) for x in adds)
        if self.bar is not None:
            a = np.asarray(self.adds, dtype=np.float64)
            ok = a[np.isfinite(a)]
            self.bar.set_postfix_str(f"ADD-S {1000.0 * ok.mean():.1f} mm, AUC {100.0 * auc(a):.1f} %" if ok.size
                                     else "ADD-S -", refresh=False)
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _estimate(ds: BopDataset, est: PoseEstimator, objects: _Objects, out: Path, targets: list[Target],
              dets: dict | None, max_overlays: int, log: Log | None, progress: bool = False) -> dict[str, Any]:
    records: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    failures: list[str] = []
    by_image: dict[tuple[int, int], list[Target]] = {}
    for t in targets:
        by_image.setdefault((t.scene_id, t.im_id), []).append(t)
    overlays, done, times = 0, 0, []
    bar = _Progress(len(targets), "target", progress)
    try:
        for (sid, im), tgts in by_image.items():
            img = ds.image(sid, im)
            h, w = img["depth"].shape
            start = time.perf_counter()
            try:
                obs = est.observe(img["rgb"], img["depth"], img["K"])
            except InputError as exc:  # e.g. an image without any depth: its targets fail, the evaluation goes on
                obs = None
                failures.append(f"scene {sid} image {im}: {exc}")
            estimates: list[tuple[Target, np.ndarray | None, float]] = []
            for t in tgts:
                inst = img["instances"][t.inst]
                det = (_gt_detection(inst, (h, w)) if dets is None
                       else _file_detection(dets.get((sid, im), []), inst, (h, w)))
                T_est, score = None, math.nan
                if obs is None:
                    pass
                elif det is None:
                    failures.append(f"scene {sid} image {im} obj {t.obj_id} (instance {t.inst}): no detection")
                else:
                    obj = objects[t.obj_id]
                    try:
                        res = est.register_observation(obs, det, obj.estimate_model, obj.info)
                        T_est, score = res.pose, res.score
                        times.append(res.timings["total"])
                    except InputError as exc:
                        failures.append(f"scene {sid} image {im} obj {t.obj_id} (instance {t.inst}): {exc}")
                estimates.append((t, T_est, score))
            image_time = time.perf_counter() - start
            for t, T_est, score in estimates:
                inst = img["instances"][t.inst]
                obj = objects[t.obj_id]
                err = pose_errors(T_est, inst["T_cam_obj"], obj, img["K"], img["depth"], est)
                records.append({"scene_id": sid, "im_id": im, "obj_id": t.obj_id, "inst": t.inst, "score": score,
                                **err, "diameter": obj.diameter, "width": w})
                if T_est is not None:
                    rows.append({"scene_id": sid, "im_id": im, "obj_id": t.obj_id, "score": score,
                                 "T_cam_obj": T_est, "time": image_time})
            if overlays < max_overlays:
                _overlay(out, sid, im, img, [(objects[t.obj_id].model, img["instances"][t.inst]["T_cam_obj"], T)
                                             for t, T, _ in estimates], est)
                overlays += 1
            done += len(tgts)
            bar.update(len(tgts), [r["adds"] for r in records[-len(tgts):]])
            if log and bar.bar is None:
                log(f"[{done}/{len(targets)}] scene {sid} image {im}: {len(tgts)} target(s) in {image_time:.2f} s; "
                    f"{bar.running()}")
    finally:
        bar.close()
    return {"records": records, "rows": rows, "failures": failures,
            "time_per_target_s": float(np.mean(times)) if times else math.nan}


def _track(ds: BopDataset, est: PoseEstimator, objects: _Objects, out: Path, obj_ids: set[int] | None,
           max_objects: int | None, max_frames: int | None, iterations: int, loss_threshold: float | None,
           min_visib: float, max_overlays: int, log: Log | None, progress: bool = False) -> dict[str, Any]:
    records: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    per_frame: list[dict[str, Any]] = []
    failures: list[str] = []
    sequences = {sid: ds.image_ids(sid)[:max_frames] if max_frames else ds.image_ids(sid) for sid in ds.scene_ids()}
    bar = _Progress(sum(max(0, len(f) - 1) for f in sequences.values() if len(f) >= 2), "frame", progress)
    try:
        _track_sequences(ds, est, objects, out, sequences, obj_ids, max_objects, iterations, loss_threshold,
                         min_visib, max_overlays, log, bar, records, rows, per_frame, failures)
    finally:
        bar.close()
    track_time = sum(f["time_s"] for f in per_frame)
    n_frames = len(per_frame)
    return {"records": records, "rows": rows, "failures": failures, "per_frame": per_frame,
            "tracking_hz": n_frames / track_time if track_time > 0 else math.nan}


def _track_sequences(ds: BopDataset, est: PoseEstimator, objects: _Objects, out: Path,
                     sequences: dict[int, list[int]], obj_ids: set[int] | None, max_objects: int | None,
                     iterations: int, loss_threshold: float | None, min_visib: float, max_overlays: int,
                     log: Log | None, bar: _Progress, records: list, rows: list, per_frame: list,
                     failures: list) -> None:
    """Track every sequence (scene id -> frame ids), appending to the output lists (see :func:`_track`)."""
    for sid, frames in sequences.items():
        if len(frames) < 2:
            failures.append(f"scene {sid}: {len(frames)} frame(s), tracking needs at least 2")
            continue
        first = ds.image(sid, frames[0])
        start = [i for i, ins in enumerate(first["instances"])
                 if (obj_ids is None or ins["obj_id"] in obj_ids)
                 and (ins["visib_fract"] is None or ins["visib_fract"] >= min_visib)]
        start = start[:max_objects] if max_objects else start
        current: dict[str, Any] = {}

        def gt_detector(rgb, depth, K, inst, current=current):
            j = current["match"].get(inst)
            if j is None:
                return None
            return _gt_detection(current["img"]["instances"][j], current["img"]["depth"].shape)

        tracker = PoseTracker(est, iterations, loss_threshold, gt_detector if loss_threshold is not None else None)
        for i in start:
            obj = objects[first["instances"][i]["obj_id"]]
            tracker.add(i, obj.estimate_model, pose=first["instances"][i]["T_cam_obj"], symmetries=obj.info)
        overlay_every = max(1, (len(frames) - 1) // max(1, max_overlays)) if max_overlays else 0
        last_gt = {i: first["instances"][i]["T_cam_obj"] for i in start}
        for n, im in enumerate(frames[1:], start=1):
            img = ds.image(sid, im)
            match = match_instances(last_gt, {i: first["instances"][i]["obj_id"] for i in start}, img["instances"])
            last_gt.update({i: img["instances"][j]["T_cam_obj"] for i, j in match.items()})
            current["img"], current["match"] = img, match
            t0 = time.perf_counter()
            poses = tracker.track(img["rgb"], img["depth"], img["K"])
            dt = time.perf_counter() - t0
            frame_adds = []
            for i, T in poses.items():
                ins = img["instances"][match[i]] if i in match else None
                oid = first["instances"][i]["obj_id"]
                if ins is None:
                    failures.append(f"scene {sid} frame {im}: instance {i} (obj {oid}) is not labelled in this frame")
                    continue
                st = tracker.states[i]
                rows.append({"scene_id": sid, "im_id": im, "obj_id": oid, "score": st.score if st.score is not None
                             else 1.0, "T_cam_obj": T, "time": dt})
                if ins["visib_fract"] is not None and ins["visib_fract"] < min_visib:
                    continue
                obj = objects[oid]
                err = pose_errors(T, ins["T_cam_obj"], obj, img["K"], img["depth"], est)
                records.append({"scene_id": sid, "im_id": im, "obj_id": oid, "inst": i, "score": st.score, **err,
                                "diameter": obj.diameter, "width": img["depth"].shape[1], "lost": st.lost,
                                "registrations": st.registrations})
                frame_adds.append(err["adds"])
            per_frame.append({"scene_id": sid, "im_id": im, "objects": len(frame_adds),
                              "adds_mean_mm": float(np.mean(frame_adds) * 1000.0) if frame_adds else math.nan,
                              "time_s": dt})
            if overlay_every and n % overlay_every == 0 and n // overlay_every <= max_overlays:
                _overlay(out, sid, im, img, [(objects[first["instances"][i]["obj_id"]].model,
                                              img["instances"][match[i]]["T_cam_obj"], T) for i, T in poses.items()
                                             if i in match], est)
            bar.update(1, frame_adds)
            if log and bar.bar is None and n % 10 == 0:
                log(f"scene {sid}: frame {n}/{len(frames) - 1}, {len(poses)} object(s), {dt * 1000:.0f} ms; "
                    f"{bar.running()}")


def match_instances(last: dict[int, np.ndarray], obj_ids: dict[int, int],
                    instances: list[dict[str, Any]]) -> dict[int, int]:
    """Track id -> index into this frame's ``instances``: the entry of the same obj_id whose ground-truth
    translation is nearest the track's previous one (each entry used once).

    ``scene_gt.json`` lists the objects in each frame's frustum (BOP), so an entry's position changes when an
    object enters or leaves the view, and BOP has no instance id across frames; objects of a scene move little
    between frames of a sequence, so the nearest same-object entry is the same instance. Tracks with no entry
    (the object left the frustum) are absent.
    """
    pairs = sorted((float(np.linalg.norm(ins["T_cam_obj"][:3, 3] - last[i][:3, 3])), i, j)
                   for i in last for j, ins in enumerate(instances) if ins["obj_id"] == obj_ids[i])
    match: dict[int, int] = {}
    used: set[int] = set()
    for _, i, j in pairs:
        if i not in match and j not in used:
            match[i] = j
            used.add(j)
    return match


# -------------------------------------------------------------------------------------- detections


def _gt_detection(inst: dict[str, Any], shape: tuple[int, int]) -> Any:
    """The ground-truth visible mask, else the visible box; None when neither has any pixel."""
    mask = BopDataset.mask_visib(inst, shape)
    if mask is not None and mask.any():
        return mask
    box = inst.get("bbox_visib")
    if box is not None and box[2] > 0 and box[3] > 0:
        return list(box)
    return None


def _file_detection(dets: Iterable[dict[str, Any]], inst: dict[str, Any], shape: tuple[int, int]) -> Any:
    cands = [d for d in dets if d["obj_id"] == inst["obj_id"]]
    if not cands:
        return None
    gt_box = inst.get("bbox_visib")
    if gt_box is not None:
        best = max(cands, key=lambda d: (box_iou(d["bbox"], gt_box), d["score"]))
    else:
        best = max(cands, key=lambda d: d["score"])
    return detection_to_mask_or_box(best, shape)


# ------------------------------------------------------------------------------------------ outputs


def _overlay(out: Path, sid: int, im: int, img: dict[str, Any],
             items: Sequence[tuple[MeshModel, np.ndarray, np.ndarray | None]], est: PoseEstimator) -> None:
    """Write ``overlays/{sid}_{im}.png``: GT contours (green) and estimates (magenta) of ``(model, T_gt, T_est)``."""
    h, w = img["depth"].shape
    masks, colors = [], []
    for model, T_gt, T_est in items:
        key = est.renderer.add(model)
        poses = [T_gt] + ([T_est] if T_est is not None else [])
        rendered = est.renderer.render_full([key] * len(poses), np.stack(poses), img["K"], w, h, ("mask",))["mask"]
        masks.append(rendered[0])
        colors.append(GT_COLOR)
        if T_est is not None:
            masks.append(rendered[1])
            colors.append(ESTIMATE_COLOR)
    (out / "overlays").mkdir(exist_ok=True)
    Image.fromarray(draw_contours(img["rgb"], masks, colors)).save(out / "overlays" / f"{sid:06d}_{im:06d}.png")


def _write_errors(path: Path, records: Sequence[dict[str, Any]]) -> None:
    keys = ["scene_id", "im_id", "obj_id", "inst", "score", "add", "adds", "rot_deg", "trans_m", "mssd", "mspd",
            "vsd_mean", "diameter"]
    extra = [k for k in ("lost", "registrations") if records and k in records[0]]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys + extra)
        for r in records:
            w.writerow([r["scene_id"], r["im_id"], r["obj_id"], r["inst"], _num(r["score"]), _num(r["add"]),
                        _num(r["adds"]), _num(r["rot_deg"]), _num(r["trans_m"]), _num(r["mssd"]), _num(r["mspd"]),
                        _num(float(np.mean(r["vsd"]))), _num(r["diameter"])] + [r[k] for k in extra])


def _write_per_object(out: Path, per_object: dict[str, dict[str, float]]) -> None:
    cols = [("ADD-S_AUC", "ADD-S AUC %", 100), ("ADD_AUC", "ADD AUC %", 100), ("ADD-S_0.1d", "ADD-S-0.1d %", 100),
            ("ADD_0.1d", "ADD-0.1d %", 100), ("AR", "AR %", 100), ("rot_err_deg_median", "rot err med (deg)", 1),
            ("trans_err_mm_median", "trans err med (mm)", 1)]
    with open(out / "per_object.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["obj_id", "n"] + [c[0] for c in cols])
        for oid, m in per_object.items():
            w.writerow([oid, m["n"]] + [_num(m[c[0]]) for c in cols])
    lines = ["| obj_id | n | " + " | ".join(c[1] for c in cols) + " |", "|" + "---|" * (len(cols) + 2)]
    for oid, m in per_object.items():
        lines.append(f"| {oid} | {m['n']} | " + " | ".join(f"{m[c[0]] * c[2]:.1f}" for c in cols) + " |")
    (out / "per_object.md").write_text("\n".join(lines) + "\n")


def _num(x: Any) -> str:
    if x is None:
        return ""
    x = float(x)
    return "inf" if math.isinf(x) else ("nan" if math.isnan(x) else f"{x:.6g}")


def _finite(x: Any) -> Any:
    """JSON-safe copy: inf and NaN become None."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
