"""The two loops of an evaluation: estimation over a dataset's targets, tracking through its sequences.

Both fill the same lists: error records (:func:`inference.scoring.pose_errors` plus ids), BOP CSV rows, and
failures (one line each: what failed and why); they draw overlays as they go and report progress (a tqdm bar, or
a log line per image, every 10 frames when tracking, with the running mean ADD-S and its AUC).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from dataset.reader import BopDataset, Target
from geometry.recall import auc
from inference.detections import file_detection, gt_detection
from inference.estimator import PoseEstimator
from inference.inputs import InputError
from inference.report import write_overlay
from inference.scoring import EvalObjects, pose_errors
from inference.tracker import PoseTracker

Log = Callable[[str], None]


@dataclass(frozen=True)
class EvalOptions:
    """What an evaluation measures and how (``evaluate``'s keyword arguments of the same names)."""

    split: str | None = None
    detections: str | Path = "gt"
    track: bool = False
    max_targets: int | None = None
    max_frames: int | None = None
    loss_threshold: float | None = None
    min_visib_fract: float = 0.1
    max_points: int = 2000
    max_overlays: int = 10


@dataclass
class EvalRun:
    """One evaluation: its dataset, estimator, objects, output folder and options, and how it reports progress."""

    ds: BopDataset
    est: PoseEstimator
    objects: EvalObjects
    out: Path
    opts: EvalOptions
    log: Log | None = None
    progress: bool = False


@dataclass
class _Collected:
    """What the loops append to: error records, BOP CSV rows, failures and (tracking) per-frame numbers."""

    records: list[dict[str, Any]] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    per_frame: list[dict[str, Any]] = field(default_factory=list)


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


# ------------------------------------------------------------------------------------------ estimation

def estimate_targets(run: EvalRun, targets: list[Target], dets: dict | None) -> dict[str, Any]:
    """Estimate every target, image by image, from its detection (``dets`` None: the ground truth's); returns
    ``records``, ``rows``, ``failures`` and ``time_per_target_s`` (mean of the estimator's own timings)."""
    acc = _Collected()
    by_image: dict[tuple[int, int], list[Target]] = {}
    for t in targets:
        by_image.setdefault((t.scene_id, t.im_id), []).append(t)
    overlays, done, times = 0, 0, []
    bar = _Progress(len(targets), "target", run.progress)
    try:
        for (sid, im), tgts in by_image.items():
            img = run.ds.image(sid, im)
            start = time.perf_counter()
            estimates = _estimate_image(run, sid, im, img, tgts, dets, acc.failures, times)
            image_time = time.perf_counter() - start
            _score_estimates(run, sid, im, img, estimates, image_time, acc)
            if overlays < run.opts.max_overlays:
                write_overlay(run.out, sid, im, img, [(run.objects[t.obj_id].model,
                                                       img["instances"][t.inst]["T_cam_obj"], T)
                                                      for t, T, _ in estimates], run.est)
                overlays += 1
            done += len(tgts)
            bar.update(len(tgts), [r["adds"] for r in acc.records[-len(tgts):]])
            if run.log and bar.bar is None:
                run.log(f"[{done}/{len(targets)}] scene {sid} image {im}: {len(tgts)} target(s) in {image_time:.2f} "
                        f"s; {bar.running()}")
    finally:
        bar.close()
    return {"records": acc.records, "rows": acc.rows, "failures": acc.failures,
            "time_per_target_s": float(np.mean(times)) if times else math.nan}


def _estimate_image(run: EvalRun, sid: int, im: int, img: dict[str, Any], tgts: list[Target], dets: dict | None,
                    failures: list[str], times: list[float]) -> list[tuple[Target, np.ndarray | None, float]]:
    """(target, pose or None, score) of each of an image's targets; what fails is noted in ``failures``."""
    est = run.est
    h, w = img["depth"].shape
    try:
        obs = est.observe(img["rgb"], img["depth"], img["K"])
    except InputError as exc:  # e.g. an image without any depth: its targets fail, the evaluation goes on
        obs = None
        failures.append(f"scene {sid} image {im}: {exc}")
    estimates: list[tuple[Target, np.ndarray | None, float]] = []
    for t in tgts:
        inst = img["instances"][t.inst]
        det = (gt_detection(inst, (h, w)) if dets is None
               else file_detection(dets.get((sid, im), []), inst, (h, w)))
        T_est, score = None, math.nan
        if obs is None:
            pass
        elif det is None:
            failures.append(f"scene {sid} image {im} obj {t.obj_id} (instance {t.inst}): no detection")
        else:
            obj = run.objects[t.obj_id]
            try:
                res = est.register_observation(obs, det, obj.estimate_model, obj.info)
                T_est, score = res.pose, res.score
                times.append(res.timings["total"])
            except InputError as exc:
                failures.append(f"scene {sid} image {im} obj {t.obj_id} (instance {t.inst}): {exc}")
        estimates.append((t, T_est, score))
    return estimates


def _score_estimates(run: EvalRun, sid: int, im: int, img: dict[str, Any],
                     estimates: list[tuple[Target, np.ndarray | None, float]], image_time: float,
                     acc: _Collected) -> None:
    """An error record per estimate and a CSV row per pose found (``time``: the image's)."""
    w = img["depth"].shape[1]
    for t, T_est, score in estimates:
        inst = img["instances"][t.inst]
        obj = run.objects[t.obj_id]
        err = pose_errors(T_est, inst["T_cam_obj"], obj, img["K"], img["depth"], run.est)
        acc.records.append({"scene_id": sid, "im_id": im, "obj_id": t.obj_id, "inst": t.inst, "score": score,
                            **err, "diameter": obj.diameter, "width": w})
        if T_est is not None:
            acc.rows.append({"scene_id": sid, "im_id": im, "obj_id": t.obj_id, "score": score,
                             "T_cam_obj": T_est, "time": image_time})


# -------------------------------------------------------------------------------------------- tracking

def track_sequences(run: EvalRun, obj_ids: set[int] | None, iterations: int) -> dict[str, Any]:
    """Track each scene as a sequence (see :mod:`inference.evaluate`); returns ``records``, ``rows``,
    ``failures``, ``per_frame`` and ``tracking_hz`` (frames per second of tracking, all objects of a frame)."""
    acc = _Collected()
    ds, max_frames = run.ds, run.opts.max_frames
    sequences = {sid: ds.image_ids(sid)[:max_frames] if max_frames else ds.image_ids(sid) for sid in ds.scene_ids()}
    bar = _Progress(sum(max(0, len(f) - 1) for f in sequences.values() if len(f) >= 2), "frame", run.progress)
    try:
        for sid, frames in sequences.items():
            if len(frames) < 2:
                acc.failures.append(f"scene {sid}: {len(frames)} frame(s), tracking needs at least 2")
                continue
            _track_sequence(run, sid, frames, obj_ids, iterations, bar, acc)
    finally:
        bar.close()
    track_time = sum(f["time_s"] for f in acc.per_frame)
    n_frames = len(acc.per_frame)
    return {"records": acc.records, "rows": acc.rows, "failures": acc.failures, "per_frame": acc.per_frame,
            "tracking_hz": n_frames / track_time if track_time > 0 else math.nan}


def _track_sequence(run: EvalRun, sid: int, frames: list[int], obj_ids: set[int] | None, iterations: int,
                    bar: _Progress, acc: _Collected) -> None:
    """Track the objects visible in the first frame from their ground-truth poses through the other frames."""
    first = run.ds.image(sid, frames[0])
    opts = run.opts
    start = [i for i, ins in enumerate(first["instances"])
             if (obj_ids is None or ins["obj_id"] in obj_ids)
             and (ins["visib_fract"] is None or ins["visib_fract"] >= opts.min_visib_fract)]
    start = start[:opts.max_targets] if opts.max_targets else start
    current: dict[str, Any] = {}
    tracker = _start_tracker(run, first, start, iterations, current)
    overlay_every = max(1, (len(frames) - 1) // max(1, opts.max_overlays)) if opts.max_overlays else 0
    last_gt = {i: first["instances"][i]["T_cam_obj"] for i in start}
    track_obj = {i: first["instances"][i]["obj_id"] for i in start}
    for n, im in enumerate(frames[1:], start=1):
        img = run.ds.image(sid, im)
        match = match_instances(last_gt, track_obj, img["instances"])
        last_gt.update({i: img["instances"][j]["T_cam_obj"] for i, j in match.items()})
        current["img"], current["match"] = img, match
        t0 = time.perf_counter()
        poses = tracker.track(img["rgb"], img["depth"], img["K"])
        dt = time.perf_counter() - t0
        frame_adds = _score_frame(run, sid, im, img, track_obj, match, poses, tracker, dt, acc)
        acc.per_frame.append({"scene_id": sid, "im_id": im, "objects": len(frame_adds),
                              "adds_mean_mm": float(np.mean(frame_adds) * 1000.0) if frame_adds else math.nan,
                              "time_s": dt})
        if overlay_every and n % overlay_every == 0 and n // overlay_every <= opts.max_overlays:
            write_overlay(run.out, sid, im, img, [(run.objects[track_obj[i]].model,
                                                   img["instances"][match[i]]["T_cam_obj"], T)
                                                  for i, T in poses.items() if i in match], run.est)
        bar.update(1, frame_adds)
        if run.log and bar.bar is None and n % 10 == 0:
            run.log(f"scene {sid}: frame {n}/{len(frames) - 1}, {len(poses)} object(s), {dt * 1000:.0f} ms; "
                    f"{bar.running()}")


def _start_tracker(run: EvalRun, first: dict[str, Any], start: list[int], iterations: int,
                   current: dict[str, Any]) -> PoseTracker:
    """A tracker holding the instances ``start`` of the first frame at their ground-truth poses; with a loss
    threshold, a lost object is registered again from the ground-truth detection of the frame in ``current``
    (``img``, and ``match``: track id -> instance index)."""

    def gt_detector(rgb, depth, K, inst, current=current):
        j = current["match"].get(inst)
        if j is None:
            return None
        return gt_detection(current["img"]["instances"][j], current["img"]["depth"].shape)

    loss_threshold = run.opts.loss_threshold
    tracker = PoseTracker(run.est, iterations, loss_threshold, gt_detector if loss_threshold is not None else None)
    for i in start:
        obj = run.objects[first["instances"][i]["obj_id"]]
        tracker.add(i, obj.estimate_model, pose=first["instances"][i]["T_cam_obj"], symmetries=obj.info)
    return tracker


def _score_frame(run: EvalRun, sid: int, im: int, img: dict[str, Any], track_obj: dict[int, int],
                 match: dict[int, int], poses: dict[int, np.ndarray], tracker: PoseTracker, dt: float,
                 acc: _Collected) -> list[float]:
    """A CSV row per tracked pose and an error record per visible one; returns the frame's ADD-S values."""
    frame_adds = []
    for i, T in poses.items():
        ins = img["instances"][match[i]] if i in match else None
        oid = track_obj[i]
        if ins is None:
            acc.failures.append(f"scene {sid} frame {im}: instance {i} (obj {oid}) is not labelled in this frame")
            continue
        st = tracker.states[i]
        acc.rows.append({"scene_id": sid, "im_id": im, "obj_id": oid, "score": st.score if st.score is not None
                         else 1.0, "T_cam_obj": T, "time": dt})
        if ins["visib_fract"] is not None and ins["visib_fract"] < run.opts.min_visib_fract:
            continue
        obj = run.objects[oid]
        err = pose_errors(T, ins["T_cam_obj"], obj, img["K"], img["depth"], run.est)
        acc.records.append({"scene_id": sid, "im_id": im, "obj_id": oid, "inst": i, "score": st.score, **err,
                            "diameter": obj.diameter, "width": img["depth"].shape[1], "lost": st.lost,
                            "registrations": st.registrations})
        frame_adds.append(err["adds"])
    return frame_adds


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
